"""Named, seeded scenario generators: stage 1, the 7 stage-2 training scenarios, evaluation and
generalization scenarios of Long et al. (ICRA 2018), sections IV-C and V.

A generator is a callable ``gen(rng: np.random.Generator) -> Scenario``; every call draws a new,
validated layout from ``rng`` (and only from ``rng``: same generator state, same scenario).
Get one by name::

    gen = get_generator("train_circle")              # default robot count
    gen = get_generator("circle", num_robots=12)     # evaluation circle with 12 robots
    gen = get_generator("random_eval", index=3)      # 4th of the 5 fixed random layouts
    sc = gen(np.random.default_rng(0))

Every scenario is built in its own frame around the origin: the simulator keeps groups apart,
so scenarios never need to be laid out side by side in one big world.

Conventions (full list of scenarios, sizes and robot counts: ``config/scenarios/README.md``):

* Robots are discs of radius :data:`~drl_maca.sim.scenario.DEFAULT_RADIUS` (0.12 m) unless a
  scenario says otherwise (``radius=`` changes it where a scenario takes it).
* Time limit (:func:`time_limit_for`): ``ceil(max(floor, factor * L / V_MAX))`` seconds, with
  ``L`` the longest nominal path of the scenario's robots (straight start -> goal, or through the
  passage for the wall-gap and narrow-room scenarios) and ``V_MAX = 1 m/s``. Training scenarios
  use factor 2, floor 15 s (timeouts only waste robot-time there); evaluation and
  generalization scenarios use factor 3, floor 20 s.
* Training scenarios (``random_open`` and ``train_*``) draw starts and goals in start / arrival
  areas at every call, with headings uniform in [-pi, pi). Obstacles are fixed except in
  ``train_random`` (the paper's scenario 7), whose obstacles are redrawn every episode.
* Evaluation and generalization scenarios have a fixed nominal layout (coordinates rounded to
  1e-6 m / rad so that the shipped YAML files reproduce them exactly); the rng only adds
  Gaussian noise of std ``jitter`` (default 0.01: metres for x, y and radians for the heading)
  to every start pose so that repeats differ. ``jitter=0`` gives the exact nominal layout (the
  rng is then not used at all).
"""
from __future__ import annotations

import copy
import inspect
import math
from typing import Callable, Optional, Sequence

import numpy as np

from drl_maca.sim.scenario import (DEFAULT_RADIUS, RobotSpec, Scenario, ScenarioError, ScenarioGenerator,
                                   _point_in_polygon, nearest_points_on_segments)

__all__ = [
    "SCENARIOS",
    "SCENARIO_KIND",
    "DEFAULT_NUM_ROBOTS",
    "STAGE1",
    "STAGE2",
    "STAGE2_MIXES",
    "BUILTIN_FILES",
    "NamedGenerator",
    "get_generator",
    "stage1_generators",
    "stage2_generators",
    "stage2_mix_entries",
    "time_limit_for",
    "circle_radius",
    "apply_jitter",
    "V_MAX",
    "DEFAULT_JITTER",
    "MIN_SEPARATION",
]

#: Top speed [m/s] used by the time-limit rule (the paper's v_max).
V_MAX = 1.0
#: (factor, floor [s]) of the time-limit rule for training scenarios.
TRAIN_TIME_RULE = (2.0, 15.0)
#: (factor, floor [s]) of the time-limit rule for evaluation / generalization scenarios.
EVAL_TIME_RULE = (3.0, 20.0)
#: Default start-pose noise of evaluation scenarios: std [m] of x and y, std [rad] of theta.
DEFAULT_JITTER = 0.01
#: Minimum distance [m] between two sampled starts (and between two sampled goals).
MIN_SEPARATION = 0.6
#: Extra clearance [m] between a sampled start / goal footprint and any obstacle.
OBSTACLE_MARGIN = 0.15
#: Circle scenarios: arc length [m] per robot on the circle and smallest radius [m].
CIRCLE_SPACING = 0.6
CIRCLE_MIN_RADIUS = 4.0
#: Nominal (evaluation) layouts are rounded to this many decimals (1 micrometre).
NOMINAL_DECIMALS = 6

_TWO_PI = 2.0 * math.pi


# ----------------------------------------------------------------------------- small helpers
def time_limit_for(path_lengths: Sequence[float], train: bool) -> float:
    """Episode time limit [s]: ``ceil(max(floor, factor * max(path_lengths) / V_MAX))``.

    ``train=True`` uses :data:`TRAIN_TIME_RULE` (2 x, at least 15 s), otherwise
    :data:`EVAL_TIME_RULE` (3 x, at least 20 s).
    """
    factor, floor = TRAIN_TIME_RULE if train else EVAL_TIME_RULE
    longest = float(max(path_lengths)) if len(path_lengths) else 0.0
    return float(math.ceil(max(floor, factor * longest / V_MAX) - 1e-4))  # 1e-4: rounding slack


def circle_radius(num_robots: int, spacing: float = CIRCLE_SPACING) -> float:
    """Radius [m] of an evaluation circle: ``max(4.0, N * spacing / (2 pi))``, spacing 0.6 m."""
    return max(CIRCLE_MIN_RADIUS, num_robots * spacing / _TWO_PI)


def _wrap(a):
    """Angle wrapped to [-pi, pi) (a float, or elementwise on an array)."""
    return (a + math.pi) % _TWO_PI - math.pi


def _r(x: float) -> float:
    """Round a nominal coordinate to NOMINAL_DECIMALS (and turn -0.0 into 0.0)."""
    return round(float(x), NOMINAL_DECIMALS) + 0.0


def _dist(a, b) -> float:
    return float(math.hypot(a[0] - b[0], a[1] - b[1]))


def _disc(start, goal, radius=DEFAULT_RADIUS) -> RobotSpec:
    return RobotSpec(
        start=(float(start[0]), float(start[1]), float(start[2])),
        goal=(float(goal[0]), float(goal[1])),
        radius=float(radius),
    )


def _rect_poly(x0: float, x1: float, y0: float, y1: float) -> list:
    """Axis-aligned rectangle as a counter-clockwise polygon."""
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def _box(x0: float, x1: float, y0: float, y1: float) -> list:
    """The 4 walls of an axis-aligned box as segments."""
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


def _closed(points) -> list:
    """Closed outline through ``points`` as wall segments."""
    n = len(points)
    return [(*points[k], *points[(k + 1) % n]) for k in range(n)]


def apply_jitter(scenario: Scenario, rng: np.random.Generator, jitter: float) -> Scenario:
    """A copy of ``scenario`` whose start poses got N(0, jitter^2) noise (x, y [m]; theta [rad]).

    Goals and obstacles are unchanged. ``jitter == 0`` returns an exact deep copy without
    touching ``rng``.
    """
    sc = copy.deepcopy(scenario)
    if jitter == 0:
        return sc
    noise = rng.normal(0.0, jitter, size=(sc.num_robots, 3))
    for r, e in zip(sc.robots, noise):
        x, y, th = r.start
        r.start = (float(x + e[0]), float(y + e[1]), _wrap(float(th + e[2])))
    return sc


def _check_jitter(jitter) -> float:
    if isinstance(jitter, bool) or not isinstance(jitter, (int, float)) or not (math.isfinite(jitter) and jitter >= 0):
        raise ValueError(f"jitter: expected a number >= 0 (std of the start noise, m and rad), got {jitter!r}")
    if jitter > 0.2:
        raise ValueError(f"jitter: {jitter} is too large for a fixed layout (use <= 0.2; the default is {DEFAULT_JITTER})")
    return float(jitter)


class _Obstacles:
    """Obstacle set with a point clearance query (used while sampling starts and goals)."""

    def __init__(self, segments=(), circles=(), polygons=()):
        self.segments = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        self.circles = np.asarray(circles, dtype=np.float64).reshape(-1, 3)
        self.polygons = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in polygons]
        edges = [self.segments] + [np.concatenate([p, np.roll(p, -1, axis=0)], axis=1) for p in self.polygons]
        self._all = np.concatenate(edges, axis=0)

    def clearance(self, p) -> float:
        """Distance [m] from point p to the nearest obstacle surface; 0 inside a polygon."""
        p = np.asarray(p, dtype=np.float64)
        best = math.inf
        if len(self._all):
            q = nearest_points_on_segments(p, self._all)
            best = float(np.min(np.hypot(q[:, 0] - p[0], q[:, 1] - p[1])))
        if len(self.circles):
            best = min(best, float(np.min(np.hypot(self.circles[:, 0] - p[0], self.circles[:, 1] - p[1]) - self.circles[:, 2])))
        for poly in self.polygons:
            if _point_in_polygon(p, poly):
                return 0.0
        return max(best, 0.0)


def _place(
    rng: np.random.Generator,
    n: int,
    sample: Callable[[np.random.Generator, int], np.ndarray],
    min_sep: float,
    accept: Optional[Callable[[np.ndarray, int], bool]] = None,
    what: str = "start",
    scenario: str = "",
    tries: int = 5000,
) -> np.ndarray:
    """Rejection-sample n points (one per robot, in order) at least ``min_sep`` apart.

    ``sample(rng, i)`` proposes a point for robot i; ``accept(p, i)`` adds a per-robot test.
    Raises ScenarioError (with a hint) if a robot cannot be placed within ``tries`` proposals.
    """
    pts = np.zeros((n, 2))
    for i in range(n):
        for _ in range(tries):
            p = np.asarray(sample(rng, i), dtype=np.float64)
            if i and float(np.min(np.hypot(pts[:i, 0] - p[0], pts[:i, 1] - p[1]))) < min_sep:
                continue
            if accept is not None and not accept(p, i):
                continue
            pts[i] = p
            break
        else:
            raise ScenarioError(
                f"{scenario}: could not place the {what} of robot {i} of {n} after {tries} tries "
                f"(min separation {min_sep} m); use fewer robots or a larger area"
            )
    return pts


def _in_rect(rect):
    x0, x1, y0, y1 = rect
    return lambda rng, i: rng.uniform((x0, y0), (x1, y1))


class NamedGenerator:
    """A seeded scenario generator: ``gen(rng) -> Scenario`` (validated).

    Plain data (a module-level build function and its keyword parameters), so it pickles.

    Attributes:
        name: registry name the generator was made from.
        num_robots: number of robots (non-cooperative ones included) of every scenario drawn.
        params: keyword parameters passed to the build function.
    """

    __slots__ = ("name", "num_robots", "params", "_build")

    def __init__(self, name: str, build: Callable, num_robots: int, /, **params):
        self.name = name
        self.num_robots = int(num_robots)
        self.params = params
        self._build = build

    def __call__(self, rng) -> Scenario:
        if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
            rng = np.random.default_rng(int(rng))
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"{self.name}: expected a numpy.random.Generator (or an int seed), got {type(rng).__name__}")
        sc = self._build(rng, **self.params)
        assert sc.num_robots == self.num_robots, (sc.num_robots, self.num_robots)
        return sc.validate()

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.params.items())
        return f"NamedGenerator({self.name!r}, num_robots={self.num_robots}, {args})"

    @property
    def supports_respawn(self) -> bool:
        """True if single robots can be re-drawn while the others keep driving (see
        :meth:`respawn`; only ``random_open``, the stage-1 scenario, so far)."""
        return self.name in _RESPAWN

    def respawn(self, rng: np.random.Generator, k: int, pos: np.ndarray, goals: np.ndarray):
        """A new episode for robot ``k`` of a running scenario: ``(start (x, y, theta), goal (x, y),
        time_limit [s])``, or ``None`` if no free start / goal was found this time (try again
        later). ``pos`` / ``goals`` are the (n, 2) current positions and goals of the group's
        robots (row ``k`` is ignored). Draws only from ``rng``."""
        if not self.supports_respawn:
            raise ValueError(f"scenario {self.name!r} does not support single-robot respawn")
        return _RESPAWN[self.name](rng, k, np.asarray(pos, dtype=float), np.asarray(goals, dtype=float),
                                   **self.params)


# ============================================================================ stage 1
def _build_random_open(rng, *, n, radius, side, min_trip, max_trip):
    h = 0.5 * side
    square = _in_rect((-h, h, -h, h))
    starts = _place(rng, n, square, MIN_SEPARATION, what="start", scenario="random_open")
    goals = _place(
        rng, n, square, MIN_SEPARATION,
        accept=lambda p, i: min_trip <= _dist(p, starts[i]) <= max_trip,
        what="goal", scenario="random_open",
    )
    theta = rng.uniform(-math.pi, math.pi, n)
    robots = [_disc((*starts[i], theta[i]), goals[i], radius) for i in range(n)]
    lengths = [_dist(starts[i], goals[i]) for i in range(n)]
    return Scenario("random_open", robots, time_limit=time_limit_for(lengths, train=True))


def _respawn_random_open(rng, k, pos, goals, *, n, radius, side, min_trip, max_trip, tries=200):
    """Single-robot redraw of :func:`make_random_open`: a start >= MIN_SEPARATION from every other
    robot's *current* position, a goal ``min_trip..max_trip`` away and >= MIN_SEPARATION from
    every other goal, both in the square; the time limit of a one-robot trip."""
    h = 0.5 * side
    others = np.delete(np.arange(len(pos)), k)
    op, og = pos[others], goals[others]
    for _ in range(tries):
        s = rng.uniform(-h, h, 2)
        if len(op) and np.min(np.hypot(*(op - s).T)) < MIN_SEPARATION:
            continue
        for _ in range(20):
            g = rng.uniform(-h, h, 2)
            d = _dist(g, s)
            if min_trip <= d <= max_trip and (not len(og) or np.min(np.hypot(*(og - g).T)) >= MIN_SEPARATION):
                theta = float(rng.uniform(-math.pi, math.pi))
                return (float(s[0]), float(s[1]), theta), (float(g[0]), float(g[1])), \
                    time_limit_for([d], train=True)
    return None


def make_random_open(num_robots=None, *, radius=DEFAULT_RADIUS, side=None, min_trip=2.0, max_trip=8.0):
    """Stage 1: no obstacles; starts and goals uniform in a square of side
    ``max(8, 2.5 sqrt(N))`` m (11.2 m for 20 robots), starts and goals each >= 0.6 m apart,
    each goal 2..8 m from its start, random headings. Default 20 robots."""
    n = 20 if num_robots is None else num_robots
    side = max(8.0, 2.5 * math.sqrt(n)) if side is None else float(side)
    if not (0 < min_trip <= max_trip):
        raise ValueError(f"need 0 < min_trip <= max_trip, got {min_trip}, {max_trip}")
    return NamedGenerator("random_open", _build_random_open, n, n=n, radius=radius, side=side,
                          min_trip=float(min_trip), max_trip=float(max_trip))


#: Scenarios whose robots can be re-drawn one at a time (:meth:`NamedGenerator.respawn`).
_RESPAWN = {"random_open": _respawn_random_open}


# ============================================================================ stage 2 (Fig. 6)
def _build_areas(rng, *, name, n, radius, segments, polygons, routes, via=None):
    """Robot i takes route i % len(routes) = (start rect, goal rect); samples both, random heading.

    ``via(start, goal)`` -> list of waypoints used only for the time-limit path length.
    """
    obst = _Obstacles(segments, (), polygons)
    clear = radius + OBSTACLE_MARGIN
    k = len(routes)
    starts = _place(rng, n, lambda g, i: _in_rect(routes[i % k][0])(g, i), MIN_SEPARATION,
                    accept=lambda p, i: obst.clearance(p) > clear, what="start", scenario=name)
    goals = _place(rng, n, lambda g, i: _in_rect(routes[i % k][1])(g, i), MIN_SEPARATION,
                   accept=lambda p, i: obst.clearance(p) > clear, what="goal", scenario=name)
    theta = rng.uniform(-math.pi, math.pi, n)
    robots = [_disc((*starts[i], theta[i]), goals[i], radius) for i in range(n)]
    lengths = []
    for s, g in zip(starts, goals):
        pts = [s] + (via(s, g) if via is not None else []) + [g]
        lengths.append(sum(_dist(pts[j], pts[j + 1]) for j in range(len(pts) - 1)))
    return Scenario(name, robots, segments=segments, polygons=polygons,
                    time_limit=time_limit_for(lengths, train=True))


# Plus-shaped crossing: arms 3.2 m wide, 7 m from the centre to each closed end.
CROSSING_HALF_WIDTH = 1.6
CROSSING_ARM = 7.0


def make_train_crossing(num_robots=None, *, radius=DEFAULT_RADIUS):
    """Fig. 6 scenario 1: plus-shaped crossing corridors (arms 3.2 m wide, 14 m end to end,
    closed ends); robots start in a 2 m deep area at the end of an arm and go to the area at the
    opposite end (E<->W, N<->S, assigned round robin), so both flows meet in the crossing."""
    n = 8 if num_robots is None else num_robots
    w, a = CROSSING_HALF_WIDTH, CROSSING_ARM
    outline = [(a, -w), (a, w), (w, w), (w, a), (-w, a), (-w, w), (-a, w), (-a, -w),
               (-w, -w), (-w, -a), (w, -a), (w, -w)]
    m = 0.4  # margin of the areas to the walls
    east = (a - 2.4, a - m, -w + m, w - m)
    west = (-a + m, -a + 2.4, -w + m, w - m)
    north = (-w + m, w - m, a - 2.4, a - m)
    south = (-w + m, w - m, -a + m, -a + 2.4)
    routes = [(east, west), (west, east), (north, south), (south, north)]
    return NamedGenerator("train_crossing", _build_areas, n, name="train_crossing", n=n, radius=radius,
                          segments=_closed(outline), polygons=[], routes=routes)


# "I"-shaped room: two 7 x 5 m chambers joined by a 2 m wide, 3 m long neck.
NARROW_HALF_WIDTH = 3.5
NARROW_HALF_HEIGHT = 6.5
NECK_HALF_WIDTH = 1.0
NECK_HALF_LENGTH = 1.5


def _via_neck(s, g):
    if (s[1] > 0) == (g[1] > 0):
        return []
    k = NECK_HALF_LENGTH if s[1] > 0 else -NECK_HALF_LENGTH
    return [(0.0, k), (0.0, -k)]


def make_train_narrow_room(num_robots=None, *, radius=DEFAULT_RADIUS):
    """Fig. 6 scenario 2: an "I"-shaped room, two 7 x 5 m chambers joined by a neck 2 m wide
    and 3 m long; half the robots go from the top chamber to the bottom one, half the other way."""
    n = 6 if num_robots is None else num_robots
    a, h, nw, nl = NARROW_HALF_WIDTH, NARROW_HALF_HEIGHT, NECK_HALF_WIDTH, NECK_HALF_LENGTH
    outline = [(-a, -h), (a, -h), (a, -nl), (nw, -nl), (nw, nl), (a, nl), (a, h), (-a, h),
               (-a, nl), (-nw, nl), (-nw, -nl), (-a, -nl)]
    top = (-a + 0.5, a - 0.5, h - 2.5, h - 0.5)
    bottom = (-a + 0.5, a - 0.5, -h + 0.5, -h + 2.5)
    return NamedGenerator("train_narrow_room", _build_areas, n, name="train_narrow_room", n=n, radius=radius,
                          segments=_closed(outline), polygons=[], routes=[(top, bottom), (bottom, top)],
                          via=_via_neck)


# Box 10 x 10 m with an internal wall at y = 0 that has a 1.6 m gap centred at x = 1.
WALL_GAP_HALF = 5.0
WALL_GAP_WIDTH = 1.6
WALL_GAP_X = 1.0


def _via_gap(s, g):
    return [] if (s[1] > 0) == (g[1] > 0) else [(WALL_GAP_X, 0.0)]


def make_train_wall_gap(num_robots=None, *, radius=DEFAULT_RADIUS):
    """Fig. 6 scenario 3: a 10 x 10 m box split by an internal wall (y = 0) with one 1.6 m gap
    centred at x = 1 m; half the robots cross from below to above, half the other way."""
    n = 8 if num_robots is None else num_robots
    b, gx, gw = WALL_GAP_HALF, WALL_GAP_X, 0.5 * WALL_GAP_WIDTH
    segments = _box(-b, b, -b, b) + [(-b, 0.0, gx - gw, 0.0), (gx + gw, 0.0, b, 0.0)]
    below = (-b + 0.5, b - 0.5, -b + 0.5, -1.2)
    above = (-b + 0.5, b - 0.5, 1.2, b - 0.5)
    return NamedGenerator("train_wall_gap", _build_areas, n, name="train_wall_gap", n=n, radius=radius,
                          segments=segments, polygons=[], routes=[(below, above), (above, below)],
                          via=_via_gap)


def _build_train_circle(rng, *, n, radius, r_min, r_max, offset):
    r = float(rng.uniform(r_min, r_max))

    def sample(g, i):
        a = g.uniform(-math.pi, math.pi)
        rr = r + g.uniform(-offset, offset)
        return np.array([rr * math.cos(a), rr * math.sin(a)])

    starts = _place(rng, n, sample, MIN_SEPARATION, what="start", scenario="train_circle")
    theta = rng.uniform(-math.pi, math.pi, n)
    robots = [_disc((*starts[i], theta[i]), -starts[i], radius) for i in range(n)]
    lengths = [2.0 * math.hypot(*s) for s in starts]
    return Scenario("train_circle", robots, time_limit=time_limit_for(lengths, train=True))


def make_train_circle(num_robots=None, *, radius=DEFAULT_RADIUS, r_min=None, r_max=None, offset=0.3):
    """Fig. 6 scenario 4: open circle; every episode draws a radius uniform in
    [r_min, r_max] (default [max(3, 0.8 N / 2 pi), that + 3] m = [3, 6] m for 12 robots), random
    angles, a random radial offset in +-0.3 m per robot; goals are the exact antipodes of the
    starts through the centre."""
    n = 12 if num_robots is None else num_robots
    r_min = max(3.0, 0.8 * n / _TWO_PI) if r_min is None else float(r_min)
    r_max = r_min + 3.0 if r_max is None else float(r_max)
    if not (0 < r_min <= r_max) or not (0 <= offset < r_min):
        raise ValueError(f"need 0 < r_min <= r_max and 0 <= offset < r_min, got {r_min}, {r_max}, {offset}")
    return NamedGenerator("train_circle", _build_train_circle, n, n=n, radius=radius,
                          r_min=r_min, r_max=r_max, offset=float(offset))


def _build_train_circle_even(rng, *, n, radius, r_min, r_max, angle_noise, heading_noise):
    r = float(rng.uniform(r_min, r_max))
    phase = float(rng.uniform(-math.pi, math.pi))
    a = phase + _TWO_PI * np.arange(n) / n + rng.normal(0.0, angle_noise, n)
    starts = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    theta = _wrap(a + math.pi + rng.normal(0.0, heading_noise, n))
    robots = [_disc((*starts[i], theta[i]), -starts[i], radius) for i in range(n)]
    lengths = [2.0 * r] * n
    return Scenario("train_circle_even", robots, time_limit=time_limit_for(lengths, train=True))


def make_train_circle_even(num_robots=None, *, radius=DEFAULT_RADIUS, r_min=None, r_max=None,
                           angle_noise=0.02, heading_noise=0.2):
    """Training circle with the evaluation circle's symmetry: N robots (default 20) evenly
    spaced on a circle (random phase, angle noise ``angle_noise`` [rad] std), each facing the
    centre (heading noise ``heading_noise`` [rad] std) and going to its exact antipode; every
    episode draws a radius uniform in [r_min, r_max] (default [the evaluation radius
    ``max(4, 0.6 N / 2 pi)``, or the smallest radius at which the robots stay
    ``MIN_SEPARATION`` plus 6 sigma of angle noise apart if larger, e.g. 6.74 m for 30 robots,
    that + 2] m). Not one of the paper's Fig. 6 scenarios: its scenario 4 (``train_circle``)
    draws random angles, so the simultaneous, symmetric encounter at the centre of the
    evaluation circles is rare in training; used by the ``circles`` and ``circles_dense``
    stage-2 mixes (:data:`STAGE2_MIXES`)."""
    n = 20 if num_robots is None else num_robots
    # neighbours' gap minus 6 sigma of angle noise, per metre of radius (>= MIN_SEPARATION needed)
    per_m = 2.0 * math.sin(math.pi / n) - 6.0 * angle_noise if n > 1 else math.inf
    if r_min is None:
        r_min = circle_radius(n)
        if per_m > 0:
            r_min = max(r_min, MIN_SEPARATION / per_m * (1 + 1e-9))
    r_min = float(r_min)
    r_max = r_min + 2.0 if r_max is None else float(r_max)
    if not (0 < r_min <= r_max):
        raise ValueError(f"need 0 < r_min <= r_max, got {r_min}, {r_max}")
    if angle_noise < 0 or heading_noise < 0:
        raise ValueError(f"angle_noise and heading_noise must be >= 0 rad, got {angle_noise}, {heading_noise}")
    if r_min * per_m < MIN_SEPARATION:
        gap = 2.0 * r_min * math.sin(math.pi / n)
        raise ValueError(f"train_circle_even: {n} robots on a {r_min:g} m circle are {gap:.2f} m apart; "
                         f"need >= {MIN_SEPARATION} m plus the angle noise: raise r_min or lower the count")
    return NamedGenerator("train_circle_even", _build_train_circle_even, n, n=n, radius=radius,
                          r_min=r_min, r_max=r_max, angle_noise=float(angle_noise),
                          heading_noise=float(heading_noise))


SWAP_CORRIDOR_LENGTH = 12.0
SWAP_CORRIDOR_WIDTH = 3.0


def make_train_swap_corridor(num_robots=None, *, radius=DEFAULT_RADIUS):
    """Fig. 6 scenario 5: a closed corridor 3 m wide and 12 m long; two groups start in 2 m
    long areas at the two ends and swap ends."""
    n = 6 if num_robots is None else num_robots
    hl, hw = 0.5 * SWAP_CORRIDOR_LENGTH, 0.5 * SWAP_CORRIDOR_WIDTH
    left = (-hl + 0.4, -hl + 2.4, -hw + 0.4, hw - 0.4)
    right = (hl - 2.4, hl - 0.4, -hw + 0.4, hw - 0.4)
    return NamedGenerator("train_swap_corridor", _build_areas, n, name="train_swap_corridor", n=n, radius=radius,
                          segments=_box(-hl, hl, -hw, hw), polygons=[], routes=[(left, right), (right, left)])


def _build_train_blocked_corridor(rng, *, n, radius, length, width, passage):
    hl = 0.5 * float(rng.uniform(*length))
    hw = 0.5 * float(rng.uniform(*width))
    depth = 2.0 * hw - float(rng.uniform(*passage))
    xa, xb = (float(rng.uniform(0.8, 2.5)) for _ in range(2))

    def block(xc, top):  # 0.8 m long, ``depth`` deep, on the upper or the lower wall
        return _rect_poly(xc - 0.4, xc + 0.4, *((hw - depth, hw) if top else (-hw, -hw + depth)))

    left_on_top = rng.random() < 0.5  # which wall holds the block on the left half
    polygons = [block(-xa, left_on_top), block(xb, not left_on_top)]
    left = (-hl + 0.3, -hl + 2.0, -hw + 0.3, hw - 0.3)
    right = (hl - 2.0, hl - 0.3, -hw + 0.3, hw - 0.3)
    return _build_areas(rng, name="train_blocked_corridor", n=n, radius=radius,
                        segments=_box(-hl, hl, -hw, hw), polygons=polygons,
                        routes=[(left, right), (right, left)])


def make_train_blocked_corridor(num_robots=None, *, radius=DEFAULT_RADIUS, length=(10.0, 12.0),
                                width=(2.0, 2.6), passage=(1.4, 1.8)):
    """A narrow closed corridor redrawn every episode: length and width uniform in ``length``
    and ``width`` [m], two 0.8 m long blocks on opposite walls (centres 0.8-2.5 m left and
    right of the middle), each leaving a passage uniform in ``passage`` [m]; two groups (default
    6 robots) start in 1.7 m deep areas at the ends and swap ends. Not one of the paper's
    Fig. 6 scenarios (its corridor, ``train_swap_corridor``, is 3 m wide and empty); used by the
    ``circles_corridor`` stage-2 mix (:data:`STAGE2_MIXES`)."""
    n = 6 if num_robots is None else num_robots
    length, width, passage = (tuple(float(v) for v in x) for x in (length, width, passage))
    for name, (lo, hi) in (("length", length), ("width", width), ("passage", passage)):
        if not 0 < lo <= hi:
            raise ValueError(f"train_blocked_corridor: {name} must be (low, high) with 0 < low <= high, got {(lo, hi)}")
    if length[0] < 7.0 or passage[1] >= width[0] or passage[0] < 2.0 * radius + 0.2:
        raise ValueError("train_blocked_corridor: need length >= 7 m, passage < width and a passage of at least "
                         f"the robot diameter + 0.2 m, got length {length}, width {width}, passage {passage}")
    return NamedGenerator("train_blocked_corridor", _build_train_blocked_corridor, n, n=n, radius=radius,
                          length=length, width=width, passage=passage)


#: Narrowest passage [m] :func:`make_train_lane_block` and :func:`make_train_squeeze_corridor`
#: leave beside a block.
LANE_BLOCK_MIN_PASSAGE = 1.3


def _lane_block_layout(rng, radius, length, width, depth):
    """The corridor of ``train_lane_block`` and ``train_squeeze_corridor``: ``(hl, hw, polygons,
    left_on_top, (lo_y, hi_y))``: half length and half width [m], two blocks 0.6-1.0 m long on
    opposite walls (centres 0.8-2.0 m left and right of the middle; the left one on the upper
    wall where ``left_on_top``), and the lane a block stands in, as |y| of the robot centres:
    from just inside the block's inner edge (the disc overlaps the block by half a radius or
    more) to the wall clearance."""
    hl = 0.5 * float(rng.uniform(*length))
    hw = 0.5 * float(rng.uniform(*width))
    d = float(rng.uniform(depth[0], min(depth[1], 2.0 * hw - LANE_BLOCK_MIN_PASSAGE)))
    xa, xb = (float(rng.uniform(0.8, 2.0)) for _ in range(2))
    half = 0.5 * float(rng.uniform(0.6, 1.0))

    def block(xc, top):
        return _rect_poly(xc - half, xc + half, *((hw - d, hw) if top else (-hw, -hw + d)))

    left_on_top = rng.random() < 0.5  # the right block stands on the other wall
    polygons = [block(-xa, left_on_top), block(xb, not left_on_top)]
    lane = (hw - d + 0.5 * radius, hw - radius - OBSTACLE_MARGIN - 0.05)
    return hl, hw, polygons, left_on_top, lane


def _check_lane_block_args(name, radius, **ranges):
    """``ranges`` (length, width, depth, ...) as float pairs; ValueError naming ``name`` for a
    range that is not ``0 < low <= high``, a corridor shorter than 8 m, a passage below
    :data:`LANE_BLOCK_MIN_PASSAGE` or blocks too shallow to have a lane."""
    out = {k: tuple(float(v) for v in x) for k, x in ranges.items()}
    for key, (lo, hi) in out.items():
        if not 0 < lo <= hi:
            raise ValueError(f"{name}: {key} must be (low, high) with 0 < low <= high, got {(lo, hi)}")
    length, width, depth = out["length"], out["width"], out["depth"]
    if length[0] < 8.0 or width[0] - depth[0] < LANE_BLOCK_MIN_PASSAGE:
        raise ValueError(f"{name}: need length >= 8 m and width - depth >= {LANE_BLOCK_MIN_PASSAGE} m "
                         f"(the passage), got length {length}, width {width}, depth {depth}")
    if depth[0] < 1.5 * radius + OBSTACLE_MARGIN + 0.05:
        raise ValueError(f"{name}: depth {depth} leaves no lane for a robot of radius {radius} m; "
                         f"need depth >= {1.5 * radius + OBSTACLE_MARGIN + 0.05:.2f} m")
    return out


def _build_train_lane_block(rng, *, n, radius, length, width, depth):
    hl, hw, polygons, left_on_top, (lo_y, hi_y) = _lane_block_layout(rng, radius, length, width, depth)
    top_lane, bottom_lane = (lo_y, hi_y), (-hi_y, -lo_y)
    near_l, far_l = (top_lane, bottom_lane) if left_on_top else (bottom_lane, top_lane)
    near_r, far_r = far_l, near_l  # the right block stands on the other wall
    xl, xr = (-hl + 0.3, -hl + 1.8), (hl - 1.8, hl - 0.3)
    routes = [((*xl, *near_l), (*xr, *near_l)), ((*xr, *near_r), (*xl, *near_r)),
              ((*xl, *far_l), (*xr, *far_l)), ((*xr, *far_r), (*xl, *far_r))]
    return _build_areas(rng, name="train_lane_block", n=n, radius=radius,
                        segments=_box(-hl, hl, -hw, hw), polygons=polygons, routes=routes)


def make_train_lane_block(num_robots=None, *, radius=DEFAULT_RADIUS, length=(9.0, 12.0),
                          width=(2.0, 2.6), depth=(0.5, 0.8)):
    """A closed corridor (length and width uniform in ``length`` and ``width`` [m]) with two
    blocks 0.6-1.0 m long on opposite walls (centres 0.8-2.0 m left and right of the middle,
    ``depth`` [m] deep, leaving a passage of at least 1.3 m), where every robot starts in a
    block's lane (its disc overlaps the block's span across the corridor) and has its goal in
    the same lane at the other end, so the straight line to its goal runs into that block.
    Robot i takes route i % 4: from the left or the right end, in the lane of the first or of
    the second block it meets; random headings; default 4 robots, one per route. Not one of the
    paper's Fig. 6 scenarios: it trains the way round a block in the robot's own lane, the
    corner the evaluation corridor's outer robots drove into (docs/experiments.md, sessions 22
    and 23)."""
    n = 4 if num_robots is None else num_robots
    a = _check_lane_block_args("train_lane_block", radius, length=length, width=width, depth=depth)
    return NamedGenerator("train_lane_block", _build_train_lane_block, n, n=n, radius=radius, **a)


def _build_train_squeeze_corridor(rng, *, n, radius, length, width, depth, spacing, flows=2,
                                  name="train_squeeze_corridor"):
    hl, hw, polygons, left_on_top, (lo_y, hi_y) = _lane_block_layout(rng, radius, length, width, depth)
    if flows == 2:
        k_left = (n + 1) // 2
        groups = ((-1.0, k_left, left_on_top), (1.0, n - k_left, not left_on_top))
    else:  # one group from an end drawn at random (its first block: that end's)
        groups = ((-1.0, n, left_on_top),) if rng.random() < 0.5 else ((1.0, n, not left_on_top),)
    robots = []
    for side, k, top in groups:
        # abreast, the outer robot in the lane of the first block its group meets, the others
        # ``spacing`` apart towards the other wall
        outer = float(rng.uniform(lo_y, hi_y))
        sp = float(rng.uniform(*spacing))
        if k > 1:  # closer where the group would not fit abreast
            sp = min(sp, (outer + hi_y) / (k - 1))
        x0 = side * (hl - float(rng.uniform(0.5, 1.0)))
        for j in range(k):
            y = outer - j * sp
            y = y if top else -y
            x = x0 + float(rng.normal(0.0, 0.05))
            heading = (0.0 if side < 0 else math.pi) + float(rng.normal(0.0, 0.2))
            robots.append(_disc((x, y, _wrap(heading)), (-x, y), radius))
    lengths = [_dist(rb.start, rb.goal) for rb in robots]
    return Scenario(name, robots, segments=_box(-hl, hl, -hw, hw), polygons=polygons,
                    time_limit=time_limit_for(lengths, train=True))


def make_train_squeeze_corridor(num_robots=None, *, radius=DEFAULT_RADIUS, length=(9.0, 12.0),
                                width=(2.0, 2.6), depth=(0.5, 0.8), spacing=(0.55, 0.7)):
    """The blocks of :func:`make_train_lane_block` with two groups abreast (default 3 robots
    each) at the two ends, ``spacing`` [m] apart across the corridor (one draw per group;
    closer where the group would not fit between the block's lane and the far wall),
    the outer robot of each group in the lane of the first block its group meets and each goal
    the mirror of its start at the other end (heading along the corridor, 0.2 rad std): the
    outer robot must let its neighbour through the passage first. Not one of the paper's Fig. 6
    scenarios: the layout of the evaluation corridor (``corridor``, 3 + 3 robots 0.6 m apart,
    fixed blocks) redrawn every episode (docs/experiments.md, session 23)."""
    n = 6 if num_robots is None else num_robots
    a = _check_squeeze_args("train_squeeze_corridor", n, 2, radius, length, width, depth, spacing)
    return NamedGenerator("train_squeeze_corridor", _build_train_squeeze_corridor, n, n=n, radius=radius, **a)


def _check_squeeze_args(name, n, flows, radius, length, width, depth, spacing):
    """The checked ranges of a squeeze scenario with ``n`` robots in ``flows`` groups;
    ValueError naming ``name`` for a spacing below the robot diameter + 0.1 m or a group that
    does not fit abreast beside a block."""
    a = _check_lane_block_args(name, radius, length=length, width=width, depth=depth, spacing=spacing)
    if a["spacing"][0] < 2.0 * radius + 0.1:
        raise ValueError(f"{name}: spacing {a['spacing']} must be >= the robot diameter + 0.1 m "
                         f"({2.0 * radius + 0.1:.2f} m)")
    per_group = (n + flows - 1) // flows
    span = LANE_BLOCK_MIN_PASSAGE - 0.5 * radius - OBSTACLE_MARGIN - 0.05  # least room across a group
    if per_group > 1 and span / (per_group - 1) < 2.0 * radius + 0.1:
        raise ValueError(f"{name}: {per_group} robots per group do not fit abreast "
                         f"(at least {2.0 * radius + 0.1:.2f} m apart across {span:.2f} m); give at most "
                         f"{flows * (1 + int(span // (2.0 * radius + 0.1)))} robots")
    return a


def make_train_squeeze_flow(num_robots=None, *, radius=DEFAULT_RADIUS, length=(9.0, 12.0),
                            width=(2.0, 2.6), depth=(0.5, 0.8), spacing=(0.55, 0.7)):
    """One group of :func:`make_train_squeeze_corridor` (default 3 robots abreast) from an end
    drawn at random, nobody coming the other way: the outer robot meets the block in its lane
    beside its neighbour and must tuck in behind it, then the group meets the second block on
    the other wall. The within-flow give-way of the evaluation corridor without the two flows
    that, trained on together, learned to wait for each other (docs/experiments.md, sessions 23
    and 24). Not one of the paper's Fig. 6 scenarios."""
    n = 3 if num_robots is None else num_robots
    a = _check_squeeze_args("train_squeeze_flow", n, 1, radius, length, width, depth, spacing)
    return NamedGenerator("train_squeeze_flow", _build_train_squeeze_corridor, n, n=n, radius=radius, flows=1,
                          name="train_squeeze_flow", **a)


#: The 12 short walls of ``train_cluttered`` (room 10 x 14 m); every gap between two of them or
#: between one and the room walls is >= 1.0 m.
CLUTTER_WALLS = [
    (-3.6, -3.0, -2.4, -3.0), (-0.6, -3.0, 0.6, -3.0), (2.4, -3.0, 3.6, -3.0),
    (-4.0, -1.4, -3.2, -0.6), (-1.5, -1.6, -1.5, -0.4), (1.5, -1.6, 1.5, -0.4), (3.2, -0.6, 4.0, -1.4),
    (-3.6, 1.0, -2.4, 1.0), (-0.6, 1.0, 0.6, 1.0), (2.4, 1.0, 3.6, 1.0),
    (-1.5, 2.4, -1.5, 3.6), (1.5, 2.4, 1.5, 3.6),
]
CLUTTER_HALF_WIDTH = 5.0
CLUTTER_HALF_HEIGHT = 7.0


def make_train_cluttered(num_robots=None, *, radius=DEFAULT_RADIUS):
    """Fig. 6 scenario 6: a 10 x 14 m room whose middle band holds 12 short walls (0.8-1.2 m,
    horizontal, vertical and diagonal); half the robots cross from the bottom area
    (y in [-6.5, -4.5]) to the top one (y in [4.5, 6.5]), half the other way."""
    n = 8 if num_robots is None else num_robots
    hw, hh = CLUTTER_HALF_WIDTH, CLUTTER_HALF_HEIGHT
    bottom = (-hw + 0.5, hw - 0.5, -hh + 0.5, -hh + 2.5)
    top = (-hw + 0.5, hw - 0.5, hh - 2.5, hh - 0.5)
    return NamedGenerator("train_cluttered", _build_areas, n, name="train_cluttered", n=n, radius=radius,
                          segments=_box(-hw, hw, -hh, hh) + CLUTTER_WALLS, polygons=[],
                          routes=[(bottom, top), (top, bottom)])


def _random_obstacles(rng, n_obs, half, gap):
    """n_obs obstacles, each a disc (r 0.25-0.5 m) or a rotated square (side 0.5-1.0 m), centres
    uniform in [-half, half]^2, any two at least ``gap`` apart (by bounding circles)."""
    placed = []  # (x, y, bounding radius, kind, size, angle)
    for k in range(n_obs):
        for _ in range(5000):
            if rng.random() < 0.5:
                kind, size, ang = "disc", float(rng.uniform(0.25, 0.5)), 0.0
                bound = size
            else:
                kind, size, ang = "square", float(rng.uniform(0.5, 1.0)), float(rng.uniform(0.0, 0.5 * math.pi))
                bound = size / math.sqrt(2.0)
            c = rng.uniform(-half, half, 2)
            if all(math.hypot(c[0] - q[0], c[1] - q[1]) >= bound + q[2] + gap for q in placed):
                placed.append((float(c[0]), float(c[1]), bound, kind, size, ang))
                break
        else:
            raise ScenarioError(f"random obstacles: could not place obstacle {k} of {n_obs}; use fewer")
    circles, polygons = [], []
    for x, y, _, kind, size, ang in placed:
        if kind == "disc":
            circles.append((x, y, size))
        else:
            h = 0.5 * size
            ca, sa = math.cos(ang), math.sin(ang)
            polygons.append([(x + ca * px - sa * py, y + sa * px + ca * py)
                             for px, py in ((h, h), (-h, h), (-h, -h), (h, -h))])
    return circles, polygons


def _random_layout(rng, *, name, n, radius, n_obs, robot_half, obs_half, min_trip, gap, train):
    circles, polygons = _random_obstacles(rng, n_obs, obs_half, gap)
    obst = _Obstacles((), circles, polygons)
    clear = radius + OBSTACLE_MARGIN + 0.05
    area = _in_rect((-robot_half, robot_half, -robot_half, robot_half))
    starts = _place(rng, n, area, MIN_SEPARATION, accept=lambda p, i: obst.clearance(p) > clear,
                    what="start", scenario=name)
    goals = _place(rng, n, area, MIN_SEPARATION,
                   accept=lambda p, i: obst.clearance(p) > clear and _dist(p, starts[i]) >= min_trip,
                   what="goal", scenario=name)
    theta = rng.uniform(-math.pi, math.pi, n)
    lengths = [_dist(starts[i], goals[i]) for i in range(n)]
    return starts, goals, theta, circles, polygons, time_limit_for(lengths, train=train)


def _build_train_random(rng, *, n, radius, n_obs, robot_half, obs_half, min_trip, name="train_random"):
    starts, goals, theta, circles, polygons, tl = _random_layout(
        rng, name=name, n=n, radius=radius, n_obs=n_obs, robot_half=robot_half,
        obs_half=obs_half, min_trip=min_trip, gap=1.0, train=True)
    robots = [_disc((*starts[i], theta[i]), goals[i], radius) for i in range(n)]
    return Scenario(name, robots, circles=circles, polygons=polygons, time_limit=tl)


def make_train_random(num_robots=None, *, radius=DEFAULT_RADIUS, num_obstacles=9, min_trip=6.0):
    """Fig. 6 scenario 7: every episode draws 9 obstacles (discs r 0.25-0.5 m or rotated squares
    of side 0.5-1.0 m, centres in [-4, 4]^2 m, >= 1 m apart) and starts / goals in [-6, 6]^2 m
    (no walls), each goal >= 6 m from its start. Default 10 robots."""
    n = 10 if num_robots is None else num_robots
    return NamedGenerator("train_random", _build_train_random, n, n=n, radius=radius, n_obs=int(num_obstacles),
                          robot_half=6.0, obs_half=4.0, min_trip=float(min_trip))


def make_train_random_dense(num_robots=None, *, radius=DEFAULT_RADIUS, num_obstacles=8, min_trip=4.0):
    """Not in the paper: ``train_random`` at the density of the evaluation's random scenarios
    (``random_eval``'s distribution, new layouts every episode: starts / goals in [-5, 5]^2 m,
    each goal >= ``min_trip`` (4) m from its start, ``num_obstacles`` (8) obstacles with centres
    in [-3.5, 3.5]^2 m, >= 1 m apart; the training time limit). Default 15 robots: 1.44 times
    the robots per square metre of ``train_random:15``. Added in session 36 for the conflict
    planner's demonstrations (``drl-maca demos --policy yield:DIR``): in ``train_random`` the
    shipped model seldom meets the crowding where it collides in the evaluation. The evaluation
    layouts themselves (seeds 1000-1004) are never drawn for training."""
    n = 15 if num_robots is None else num_robots
    return NamedGenerator("train_random_dense", _build_train_random, n, n=n, radius=radius,
                          n_obs=int(num_obstacles), robot_half=5.0, obs_half=3.5, min_trip=float(min_trip),
                          name="train_random_dense")


def _build_train_arrival(rng, *, n, radius, n_obs, half, trip):
    circles, polygons = _random_obstacles(rng, n_obs, half - 1.0, 1.0)
    obst = _Obstacles((), circles, polygons)
    clear = radius + OBSTACLE_MARGIN + 0.05
    starts = _place(rng, n, _in_rect((-half, half, -half, half)), MIN_SEPARATION,
                    accept=lambda p, i: obst.clearance(p) > clear, what="start", scenario="train_arrival")

    def near_start(rng, i):
        d, a = rng.uniform(*trip), rng.uniform(-math.pi, math.pi)
        return starts[i] + d * np.array([math.cos(a), math.sin(a)])

    def free_goal(p, i):  # inside the area, clear of obstacles and of the other robots' starts
        to_starts = np.hypot(*(starts - p).T)
        to_starts[i] = math.inf
        return obst.clearance(p) > clear and max(abs(p[0]), abs(p[1])) <= half and to_starts.min() >= MIN_SEPARATION

    goals = _place(rng, n, near_start, MIN_SEPARATION, accept=free_goal, what="goal", scenario="train_arrival")
    theta = rng.uniform(-math.pi, math.pi, n)
    robots = [_disc((*starts[i], theta[i]), goals[i], radius) for i in range(n)]
    lengths = [_dist(starts[i], goals[i]) for i in range(n)]
    return Scenario("train_arrival", robots, circles=circles, polygons=polygons,
                    time_limit=time_limit_for(lengths, train=True))


def make_train_arrival(num_robots=None, *, radius=DEFAULT_RADIUS, num_obstacles=4, half=3.5,
                       trip=(0.3, 1.5)):
    """Not in the paper: the last metre of a trip. Every episode draws ``num_obstacles``
    obstacles as in ``train_random`` (centres in [-(half - 1), half - 1]^2 m, >= 1 m apart) and
    starts in [-half, half]^2 m (default 3.5), each goal ``trip`` = 0.3-1.5 m from its start
    in a random direction (>= 0.6 m from the other starts and goals), headings uniform: the
    goal is often beside or behind the robot, among other robots that stop at their goals.
    Default 10 robots. Used by the ``circles_arrival`` stage-2 mix (:data:`STAGE2_MIXES`):
    the third release's deterministic policy circled such goals at 0.15-0.4 m (turning at the
    full 1 rad/s without stopping) until it timed out, a state the paper's scenarios rarely
    reach."""
    n = 10 if num_robots is None else num_robots
    lo, hi = (float(v) for v in trip)
    if not (0 < lo <= hi) or hi >= half:
        raise ValueError(f"train_arrival: trip must be (low, high) with 0 < low <= high < half ({half}), got {trip}")
    return NamedGenerator("train_arrival", _build_train_arrival, n, n=n, radius=radius, n_obs=int(num_obstacles),
                          half=float(half), trip=(lo, hi))


def _build_train_converge(rng, *, n, radius, r_range, spacing, heading_noise):
    r = float(rng.uniform(*r_range))
    step = float(rng.uniform(*spacing)) / r  # angle between neighbours [rad]
    a = float(rng.uniform(-math.pi, math.pi)) + step * (np.arange(n) - 0.5 * (n - 1))
    starts = r * np.stack([np.cos(a), np.sin(a)], axis=1)
    theta = _wrap(a + math.pi + rng.normal(0.0, heading_noise, n))
    robots = [_disc((*starts[i], theta[i]), -starts[i], radius) for i in range(n)]
    return Scenario("train_converge", robots, time_limit=time_limit_for([2.0 * r] * n, train=True))


def make_train_converge(num_robots=None, *, radius=DEFAULT_RADIUS, r_range=(6.0, 10.0),
                        spacing=(0.6, 0.8), heading_noise=0.2):
    """Not in the paper: a converging flow. N robots (default 12) side by side on an arc of a
    circle whose radius is drawn in ``r_range`` (default 6-10 m) every episode, ``spacing``
    (default 0.6-0.8 m, one draw per episode) apart along the arc, each facing the centre
    (heading noise ``heading_noise`` [rad] std) and going to its antipode: every path passes
    the centre, so the gap to each side neighbour shrinks from the start, slowly at first,
    and the robots must give way sideways before they are shoulder to shoulder. Used by the
    ``circles_arrival_converge`` stage-2 mix (:data:`STAGE2_MIXES`): the fourth release drove
    straight at the centre of the 100-robot evaluation circle until its robots collided
    side by side about 4 m from it, where the third release had turned aside early."""
    n = 12 if num_robots is None else num_robots
    r_lo, r_hi = (float(v) for v in r_range)
    s_lo, s_hi = (float(v) for v in spacing)
    if not (0 < r_lo <= r_hi):
        raise ValueError(f"train_converge: r_range must be (low, high) with 0 < low <= high [m], got {r_range}")
    if not (MIN_SEPARATION <= s_lo <= s_hi):
        raise ValueError(f"train_converge: spacing must be (low, high) with {MIN_SEPARATION} <= low <= high [m] "
                         f"(robots closer than MIN_SEPARATION overlap at the start), got {spacing}")
    if (n - 1) * s_hi > math.pi * r_lo:
        raise ValueError(f"train_converge: {n} robots {s_hi:g} m apart do not fit on half of a {r_lo:g} m circle "
                         f"(their antipodes would overlap the arc); use fewer robots, a smaller spacing or a larger r_range")
    if heading_noise < 0:
        raise ValueError(f"train_converge: heading_noise must be >= 0 rad, got {heading_noise}")
    return NamedGenerator("train_converge", _build_train_converge, n, n=n, radius=radius, r_range=(r_lo, r_hi),
                          spacing=(s_lo, s_hi), heading_noise=float(heading_noise))


def _check_two_blocks(name, num_robots, pitch, max_columns, lateral_shift, heading_noise):
    """The options the two open-space group scenarios share, checked: the robot count (default
    12, even: two equal blocks), the pitch range, the blocks' depth, their sideways shift and the
    heading noise; returns (n, (pitch low, high))."""
    n = 12 if num_robots is None else num_robots
    if n < 2 or n % 2:
        raise ValueError(f"{name}: needs an even number of robots >= 2 (two equal groups), got {n}")
    p_lo, p_hi = (float(v) for v in pitch)
    if not (MIN_SEPARATION <= p_lo <= p_hi):
        raise ValueError(f"{name}: pitch must be (low, high) with {MIN_SEPARATION} <= low <= high [m] "
                         f"(robots closer than MIN_SEPARATION overlap at the start), got {pitch}")
    if isinstance(max_columns, bool) or not isinstance(max_columns, (int, np.integer)) or max_columns < 1:
        raise ValueError(f"{name}: max_columns must be an integer >= 1, got {max_columns!r}")
    if not 0.0 <= float(lateral_shift) <= 1.0:
        raise ValueError(f"{name}: lateral_shift must be in [0, 1] pitches, got {lateral_shift}")
    if heading_noise < 0:
        raise ValueError(f"{name}: heading_noise must be >= 0 rad, got {heading_noise}")
    return n, (p_lo, p_hi)


def _turned_groups(name, rng, starts, goals, heading, heading_noise, radius):
    """The open-space group scenarios' last step: the whole layout (starts, goals: (n, 2) [m];
    heading: (n,) [rad]) turned by a uniform angle about the origin, ``heading_noise`` [rad]
    std added to every heading; a training time limit from the longest trip."""
    a = float(rng.uniform(-math.pi, math.pi))
    c, s_ = math.cos(a), math.sin(a)
    rot = np.array([[c, -s_], [s_, c]])
    starts, goals = starts @ rot.T, goals @ rot.T
    theta = _wrap(heading + a + rng.normal(0.0, heading_noise, len(starts)))
    robots = [_disc((*starts[i], theta[i]), goals[i], radius) for i in range(len(starts))]
    lengths = np.hypot(*(goals - starts).T)
    return Scenario(name, robots, time_limit=time_limit_for(lengths, train=True))


def _build_train_group_swap(rng, *, n, radius, pitch, gap, max_columns, lateral_shift, heading_noise):
    g = n // 2
    p = float(rng.uniform(*pitch))
    front = 0.5 * float(rng.uniform(*gap))             # x of a block's front column [m]
    xy, shift = _block(rng, g, p, max_columns, lateral_shift)
    x, y = front - xy[:, 0], xy[:, 1]                     # front column first, then deeper
    left = np.stack([-x, y + 0.5 * shift], axis=1)        # the group on the left drives +x
    right = np.stack([x, y - 0.5 * shift], axis=1)
    starts = np.concatenate([left, right])
    goals = starts * np.array([-1.0, 1.0])                # the mirror point (-x, y)
    heading = np.concatenate([np.zeros(g), np.full(g, math.pi)])
    return _turned_groups("train_group_swap", rng, starts, goals, heading, heading_noise, radius)


def make_train_group_swap(num_robots=None, *, radius=DEFAULT_RADIUS, pitch=(0.7, 0.9), gap=(5.0, 9.0),
                          max_columns=3, lateral_shift=0.5, heading_noise=0.2):
    """Not in the paper: two groups swap sides head-on in open space. N robots (default 12,
    an even count) in two equal blocks facing each other, ``pitch`` (default 0.7-0.9 m, one
    draw per episode) between neighbours, 1 to ``max_columns`` columns deep (the rest of a
    block in rows across), the front columns ``gap`` (default 5-9 m) apart; the blocks are
    shifted sideways against each other by up to ``lateral_shift`` pitches, and the layout is
    turned by a uniform angle. Every robot goes to the mirror point of its start across the
    middle line, so the two blocks must pass through each other. Headings: towards the other
    block, ``heading_noise`` [rad] std. The evaluation's group swap (:func:`make_group_swap`,
    2 x 3 blocks, 0.8 m pitch, 7.2 m apart) is one layout of this family; used as a training
    group for the imitation of teacher models (``PPOConfig.teacher_groups``)."""
    n, (p_lo, p_hi) = _check_two_blocks("train_group_swap", num_robots, pitch, max_columns, lateral_shift, heading_noise)
    g_lo, g_hi = (float(v) for v in gap)
    if not (MIN_SEPARATION <= g_lo <= g_hi):
        raise ValueError(f"train_group_swap: gap must be (low, high) with {MIN_SEPARATION} <= low <= high [m] "
                         f"(the front columns of the two blocks), got {gap}")
    return NamedGenerator("train_group_swap", _build_train_group_swap, n, n=n, radius=radius,
                          pitch=(p_lo, p_hi), gap=(g_lo, g_hi), max_columns=int(max_columns),
                          lateral_shift=float(lateral_shift), heading_noise=float(heading_noise))


def _block(rng, g, p, max_columns, lateral_shift):
    """One block of ``g`` robots ``p`` m apart for the open-space group scenarios, driving +x:
    1 to ``max_columns`` columns deep (one draw; the rest in rows across), the front column at
    x = 0 and the rest behind it (x < 0), the rows centred on y = 0; returns ((g, 2) positions,
    a sideways shift drawn uniform in +-``lateral_shift`` pitches [m], not applied)."""
    cols = int(rng.integers(1, min(max_columns, g) + 1))
    rows = -(-g // cols)                                  # ceil
    k = np.arange(g)
    col, row = k // rows, k % rows
    shift = float(rng.uniform(-lateral_shift, lateral_shift)) * p
    return np.stack([-col * p, (row - 0.5 * (rows - 1)) * p], axis=1), shift


def _build_train_group_crossing(rng, *, n, radius, pitch, lead, max_columns, lateral_shift, heading_noise):
    g = n // 2
    p = float(rng.uniform(*pitch))
    (a_xy, a_shift), (b_xy, b_shift) = (_block(rng, g, p, max_columns, lateral_shift) for _ in range(2))
    a_xy, b_xy = a_xy + [0.0, a_shift], b_xy + [0.0, b_shift]
    a_half, b_half = np.abs(a_xy[:, 1]).max(), np.abs(b_xy[:, 1]).max()  # half-widths across [m]
    a_depth, b_depth = -a_xy[:, 0].min(), -b_xy[:, 0].min()              # front to last column [m]
    # Front columns lead_A / lead_B before the crossing point, each at least a pitch beyond the
    # other block's half-width, so that no start lies in the other block's lane.
    lead_a = max(float(rng.uniform(*lead)), b_half + p)
    lead_b = max(float(rng.uniform(*lead)), a_half + p)
    a_start = a_xy - np.array([lead_a, 0.0])              # group A drives +x
    b_start = (b_xy - np.array([lead_b, 0.0]))[:, ::-1] * np.array([-1.0, 1.0])  # group B drives +y
    # Each block keeps its shape and ends as far beyond the crossing point as it started before it.
    a_goal = a_start + np.array([2.0 * lead_a + a_depth, 0.0])
    b_goal = b_start + np.array([0.0, 2.0 * lead_b + b_depth])
    starts, goals = np.concatenate([a_start, b_start]), np.concatenate([a_goal, b_goal])
    heading = np.concatenate([np.zeros(g), np.full(g, 0.5 * math.pi)])
    if rng.random() < 0.5:                                # B from the other side: drives -y
        starts[g:, 1] *= -1.0
        goals[g:, 1] *= -1.0
        heading[g:] = -0.5 * math.pi
    return _turned_groups("train_group_crossing", rng, starts, goals, heading, heading_noise, radius)


def make_train_group_crossing(num_robots=None, *, radius=DEFAULT_RADIUS, pitch=(0.7, 0.9), lead=(2.5, 5.0),
                              max_columns=3, lateral_shift=0.5, heading_noise=0.2):
    """Not in the paper: two groups cross at right angles in open space. N robots (default 12,
    an even count) in two equal blocks, ``pitch`` (default 0.7-0.9 m, one draw per episode)
    between neighbours, each block 1 to ``max_columns`` columns deep (the rest in rows across)
    and shifted sideways by up to ``lateral_shift`` pitches off the crossing point; group A
    drives +x, group B +y or -y (one draw), their front columns ``lead`` (default 2.5-5 m, one
    draw per block, at least a pitch beyond the other block's half-width) before the crossing
    point. Every robot's goal is straight ahead, the block ending as far beyond the crossing
    point as it started before it. The layout is turned by a uniform angle; headings along the
    travel, ``heading_noise`` [rad] std. The evaluation's group crossing
    (:func:`make_group_crossing`, 2 x 3 blocks, 0.8 m pitch, fronts 3.6 m out) is one layout of
    this family; the stage-2 mix's ``train_crossing`` is the paper's plus-shaped corridors. Used
    as a training group for the imitation of teacher models (``PPOConfig.teacher_groups``)."""
    n, (p_lo, p_hi) = _check_two_blocks("train_group_crossing", num_robots, pitch, max_columns, lateral_shift, heading_noise)
    l_lo, l_hi = (float(v) for v in lead)
    if not (0.0 < l_lo <= l_hi):
        raise ValueError(f"train_group_crossing: lead must be (low, high) with 0 < low <= high [m] "
                         f"(a front column's distance before the crossing point), got {lead}")
    return NamedGenerator("train_group_crossing", _build_train_group_crossing, n, n=n, radius=radius,
                          pitch=(p_lo, p_hi), lead=(l_lo, l_hi), max_columns=int(max_columns),
                          lateral_shift=float(lateral_shift), heading_noise=float(heading_noise))


# ============================================================================ evaluation
def _circle_robots(n, r, specs=None):
    """Nominal circle: robot k at angle 2 pi k / n, goal = exact antipode, heading to the goal."""
    robots = []
    for k in range(n):
        a = _TWO_PI * k / n
        sx, sy = _r(r * math.cos(a)), _r(r * math.sin(a))
        gx, gy = -sx + 0.0, -sy + 0.0
        th = _r(_wrap(math.atan2(gy - sy, gx - sx)))
        spec = RobotSpec(start=(sx, sy, th), goal=(gx, gy))
        if specs is not None:
            for key, val in specs[k % len(specs)].items():
                setattr(spec, key, val)
        robots.append(spec)
    return robots


def _build_fixed(rng, *, scenario, jitter):
    return apply_jitter(scenario, rng, jitter)


def _fixed(name, scenario, jitter) -> NamedGenerator:
    scenario.validate()
    return NamedGenerator(name, _build_fixed, scenario.num_robots, scenario=scenario, jitter=_check_jitter(jitter))


def make_circle(num_robots=None, *, jitter=DEFAULT_JITTER, radius=DEFAULT_RADIUS, name="circle"):
    """Evaluation circle (Table I): N robots (default 20) uniformly on a circle of radius
    ``max(4.0, N * 0.6 / (2 pi))`` m, robot k at angle 2 pi k / N, each going to its antipode
    and facing it."""
    n = 20 if num_robots is None else num_robots
    r = circle_radius(n)
    robots = _circle_robots(n, r, specs=[{"radius": float(radius)}])
    lengths = [_dist(rb.start, rb.goal) for rb in robots]
    return _fixed(name, Scenario(name, robots, time_limit=time_limit_for(lengths, train=False)), jitter)


def make_circle100(num_robots=None, *, jitter=DEFAULT_JITTER, radius=DEFAULT_RADIUS):
    """Generalization (Fig. 10): the circle with 100 robots (radius 9.549 m by the circle rule)."""
    return make_circle(100 if num_robots is None else num_robots, jitter=jitter, radius=radius, name="circle100")


RANDOM_EVAL_SEED = 1000
RANDOM_EVAL_COUNT = 5


def make_random_eval(num_robots=None, *, index=0, jitter=DEFAULT_JITTER, radius=DEFAULT_RADIUS):
    """Evaluation random scenarios (Fig. 7): 5 fixed layouts, ``index`` 0..4 drawn once from seed
    1000 + index: 15 robots with starts / goals in [-5, 5]^2 m, each goal >= 4 m from its
    start, 8 obstacles (discs / rotated squares as in ``train_random``, centres in
    [-3.5, 3.5]^2 m, >= 1 m apart), random headings. Named ``random_eval_<index>``."""
    n = 15 if num_robots is None else num_robots
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or not 0 <= index < RANDOM_EVAL_COUNT:
        raise ValueError(f"random_eval: index must be an integer 0..{RANDOM_EVAL_COUNT - 1}, got {index!r}")
    name = f"random_eval_{int(index)}"
    lay = np.random.default_rng(RANDOM_EVAL_SEED + int(index))
    starts, goals, theta, circles, polygons, _ = _random_layout(
        lay, name=name, n=n, radius=radius, n_obs=8, robot_half=5.0, obs_half=3.5, min_trip=4.0,
        gap=1.0, train=False)
    robots = [_disc((_r(s[0]), _r(s[1]), _r(t)), (_r(g[0]), _r(g[1])), radius) for s, g, t in zip(starts, goals, theta)]
    circles = [tuple(_r(v) for v in c) for c in circles]
    polygons = [[(_r(x), _r(y)) for x, y in p] for p in polygons]
    lengths = [_dist(rb.start, rb.goal) for rb in robots]
    sc = Scenario(name, robots, circles=circles, polygons=polygons, time_limit=time_limit_for(lengths, train=False))
    return _fixed("random_eval", sc, jitter)


def _fixed_count(name, num_robots, default):
    if num_robots is not None and num_robots != default:
        raise ValueError(f"{name}: the layout has {default} robots; num_robots={num_robots} is not supported")
    return default


# Group blocks: 2 columns (along the travel direction) x 3 rows, 0.8 m apart.
GROUP_PITCH = 0.8
GROUP_NEAR = 3.6  # distance [m] of a block's front column from the centre


def make_group_swap(num_robots=None, *, jitter=DEFAULT_JITTER, radius=DEFAULT_RADIUS):
    """Evaluation group swap (Fig. 8): two groups of 6 robots in 2 x 3 blocks (0.8 m pitch),
    front columns at x = -3.6 and +3.6 m, facing each other; every robot goes to the mirror
    position (-x, y), i.e. the start of the robot opposite it."""
    _fixed_count("group_swap", num_robots, 12)
    robots = []
    for side, th in ((-1.0, 0.0), (1.0, math.pi)):
        for col in (GROUP_NEAR + GROUP_PITCH, GROUP_NEAR):
            for row in (-1, 0, 1):
                x, y = _r(side * col), _r(row * GROUP_PITCH)
                robots.append(_disc((x, y, _r(_wrap(th))), (-x + 0.0, y), radius))
    lengths = [_dist(rb.start, rb.goal) for rb in robots]
    return _fixed("group_swap", Scenario("group_swap", robots, time_limit=time_limit_for(lengths, train=False)), jitter)


def make_group_crossing(num_robots=None, *, jitter=DEFAULT_JITTER, radius=DEFAULT_RADIUS):
    """Evaluation group crossing (Fig. 8): group A (6 robots, 2 x 3 block left of the centre)
    drives +x, group B (6 robots, block below the centre) drives +y; every robot's goal is 8 m
    straight ahead, so the two flows cross at right angles in the central 1.6 x 1.6 m square."""
    _fixed_count("group_crossing", num_robots, 12)
    robots = []
    travel = 2.0 * GROUP_NEAR + GROUP_PITCH  # 8.0 m
    for col in (GROUP_NEAR + GROUP_PITCH, GROUP_NEAR):
        for row in (-1, 0, 1):
            x, y = _r(-col), _r(row * GROUP_PITCH)
            robots.append(_disc((x, y, 0.0), (_r(x + travel), y), radius))
    for col in (GROUP_NEAR + GROUP_PITCH, GROUP_NEAR):
        for row in (-1, 0, 1):
            x, y = _r(row * GROUP_PITCH), _r(-col)
            robots.append(_disc((x, y, _r(0.5 * math.pi)), (x, _r(y + travel)), radius))
    lengths = [_dist(rb.start, rb.goal) for rb in robots]
    return _fixed("group_crossing", Scenario("group_crossing", robots, time_limit=time_limit_for(lengths, train=False)), jitter)


CORRIDOR_LENGTH = 10.0
CORRIDOR_WIDTH = 2.2


def make_corridor(num_robots=None, *, jitter=DEFAULT_JITTER, radius=DEFAULT_RADIUS):
    """Evaluation corridor (Fig. 7a): a closed corridor 10 m long and 2.2 m wide with two
    0.8 x 0.6 m blocks standing on opposite walls (upper wall at x = -1.5 m, lower wall at
    x = +1.5 m; each leaves a 1.6 m passage); 3 robots at each end (x = -/+4.3 m, y = -0.6, 0,
    0.6) exchange ends, each going to the mirror position (-x, y)."""
    _fixed_count("corridor", num_robots, 6)
    hl, hw = 0.5 * CORRIDOR_LENGTH, 0.5 * CORRIDOR_WIDTH
    polygons = [_rect_poly(-1.9, -1.1, hw - 0.6, hw), _rect_poly(1.1, 1.9, -hw, -hw + 0.6)]
    robots = []
    for x, th in ((-4.3, 0.0), (4.3, math.pi)):
        for y in (-0.6, 0.0, 0.6):
            robots.append(_disc((x, y, _r(th)), (-x + 0.0, y), radius))
    lengths = [_dist(rb.start, rb.goal) for rb in robots]
    sc = Scenario("corridor", robots, segments=_box(-hl, hl, -hw, hw), polygons=polygons,
                  time_limit=time_limit_for(lengths, train=False))
    return _fixed("corridor", sc, jitter)


# ============================================================================ generalization
#: The footprints of the heterogeneous team, cycled around the circle (Fig. 9a).
HETEROGENEOUS_SHAPES = [
    {"shape": "disc", "radius": 0.12},
    {"shape": "rect", "size": (0.3, 0.3)},
    {"shape": "disc", "radius": 0.2},
    {"shape": "rect", "size": (0.4, 0.25)},
]


def make_heterogeneous(num_robots=None, *, jitter=DEFAULT_JITTER):
    """Generalization (Fig. 9a): N robots (default 8) on a circle of radius 4 m (the circle rule)
    going to their antipodes, footprints cycling disc r 0.12 m, square 0.3 m, disc r 0.2 m,
    rectangle 0.4 x 0.25 m (length along the heading); antipodal robots share a footprint when N
    is a multiple of 8."""
    n = 8 if num_robots is None else num_robots
    robots = _circle_robots(n, circle_radius(n), specs=HETEROGENEOUS_SHAPES)
    lengths = [_dist(rb.start, rb.goal) for rb in robots]
    sc = Scenario("heterogeneous", robots, time_limit=time_limit_for(lengths, train=False))
    return _fixed("heterogeneous", sc, jitter)


#: The two non-cooperative agents: lane y [m], direction (+1: left to right). Each starts 1 m
#: outside the circle (x = -/+(r + 1)) and ends 3 m beyond it on the other side (x = +/-(r + 3)).
NONCOOP_LANES = [(-0.8, 1.0), (0.8, -1.0)]


def make_noncooperative(num_robots=None, *, jitter=DEFAULT_JITTER, radius=DEFAULT_RADIUS, speed=0.8):
    """Generalization (Fig. 9b): ``num_robots`` cooperative robots (default 6) on a circle (circle
    rule: r = 4 m) going to their antipodes, plus 2 non-cooperative 0.4 x 0.3 m rectangles
    (``noncooperative=True``, 0.8 m/s) that cross the circle in straight lines: along
    y = -0.8 m from x = -(r + 1) to x = r + 3 and along y = +0.8 m from x = r + 1 to
    x = -(r + 3) (for r = 4: -5 -> 7 and 5 -> -7). The scenario has ``num_robots + 2`` robots;
    the non-cooperative ones are the last two."""
    n = 6 if num_robots is None else num_robots
    r = circle_radius(n)
    robots = _circle_robots(n, r, specs=[{"radius": float(radius)}])
    for y, sign in NONCOOP_LANES:
        robots.append(RobotSpec(start=(_r(-sign * (r + 1.0)), y, _r(0.0 if sign > 0 else math.pi)),
                                goal=(_r(sign * (r + 3.0)), y), shape="rect", size=(0.4, 0.3),
                                noncooperative=True, speed=float(speed)))
    lengths = [_dist(rb.start, rb.goal) for rb in robots]
    sc = Scenario("noncooperative", robots, time_limit=time_limit_for(lengths, train=False))
    return _fixed("noncooperative", sc, jitter)


# ============================================================================ registry
#: name -> factory ``factory(num_robots=None, **kwargs) -> ScenarioGenerator``.
SCENARIOS: dict = {
    "random_open": make_random_open,
    "train_crossing": make_train_crossing,
    "train_narrow_room": make_train_narrow_room,
    "train_wall_gap": make_train_wall_gap,
    "train_circle": make_train_circle,
    "train_circle_even": make_train_circle_even,
    "train_swap_corridor": make_train_swap_corridor,
    "train_blocked_corridor": make_train_blocked_corridor,
    "train_lane_block": make_train_lane_block,
    "train_squeeze_corridor": make_train_squeeze_corridor,
    "train_squeeze_flow": make_train_squeeze_flow,
    "train_arrival": make_train_arrival,
    "train_converge": make_train_converge,
    "train_group_swap": make_train_group_swap,
    "train_group_crossing": make_train_group_crossing,
    "train_cluttered": make_train_cluttered,
    "train_random": make_train_random,
    "train_random_dense": make_train_random_dense,
    "circle": make_circle,
    "random_eval": make_random_eval,
    "group_swap": make_group_swap,
    "group_crossing": make_group_crossing,
    "corridor": make_corridor,
    "heterogeneous": make_heterogeneous,
    "noncooperative": make_noncooperative,
    "circle100": make_circle100,
}

#: name -> "stage1" | "train" | "eval" | "generalization".
SCENARIO_KIND: dict = {
    "random_open": "stage1",
    **{k: "train" for k in SCENARIOS if k.startswith("train_")},
    **{k: "eval" for k in ("circle", "random_eval", "group_swap", "group_crossing", "corridor")},
    **{k: "generalization" for k in ("heterogeneous", "noncooperative", "circle100")},
}

#: name -> number of robots of the default layout (non-cooperative robots included).
DEFAULT_NUM_ROBOTS: dict = {
    "random_open": 20, "train_crossing": 8, "train_narrow_room": 6, "train_wall_gap": 8,
    "train_circle": 12, "train_circle_even": 20, "train_swap_corridor": 6, "train_blocked_corridor": 6,
    "train_lane_block": 4, "train_squeeze_corridor": 6,
    "train_squeeze_flow": 3, "train_arrival": 10, "train_converge": 12, "train_group_swap": 12,
    "train_group_crossing": 12,
    "train_cluttered": 8, "train_random": 10, "train_random_dense": 15,
    "circle": 20, "random_eval": 15, "group_swap": 12, "group_crossing": 12, "corridor": 6,
    "heterogeneous": 8, "noncooperative": 8, "circle100": 100,
}

#: Stage 1 (paper IV-C): 20 robots in the obstacle-free random scenario.
STAGE1 = [("random_open", 20)]
#: Stage 2 (paper IV-C, Fig. 6 order 1..7): 58 robots in all.
STAGE2 = [
    ("train_crossing", 8),
    ("train_narrow_room", 6),
    ("train_wall_gap", 8),
    ("train_circle", 12),
    ("train_swap_corridor", 6),
    ("train_cluttered", 8),
    ("train_random", 10),
]
#: Stage-2 scenario mixes (``PPOConfig.stage2_mix``): ``paper`` is :data:`STAGE2`; ``circles``
#: adds two evenly spaced circles (10 and 20 robots, :func:`make_train_circle_even`) to it,
#: 88 robots in all; ``circles_corridor`` adds two narrow blocked corridors of 6 robots
#: (:func:`make_train_blocked_corridor`) to ``circles``, 100 robots; ``circles_dense`` has the
#: 7 with evenly spaced circles of 20 and 30 robots (30 on a 6.7-8.7 m circle: a larger crowd
#: at the centre than in any evaluation circle up to 20), 108 robots; ``circles_arrival`` adds
#: two groups of 10 robots that start 0.3-1.5 m from their goals (:func:`make_train_arrival`)
#: to ``circles``, 108 robots; ``circles_dense_arrival`` adds the same two groups to
#: ``circles_dense``, 128 robots; ``circles_arrival_converge`` adds two converging flows of 12
#: robots (:func:`make_train_converge`) to ``circles_arrival``, 132 robots;
#: ``circles_arrival_corridor`` adds the two blocked corridors of ``circles_corridor`` to
#: ``circles_arrival``, 120 robots; ``circles_arrival_obstacles`` adds a second copy of the three
#: static-obstacle scenarios the policy fails most (``train_wall_gap`` 8, ``train_cluttered`` 8,
#: ``train_narrow_room`` 6) to ``circles_arrival``, 130 robots.
_EVEN_CIRCLES = [("train_circle_even", 10), ("train_circle_even", 20)]
_ARRIVAL = [("train_arrival", 10)] * 2
_BLOCKED_CORRIDORS = [("train_blocked_corridor", 6)] * 2
_DENSE_CIRCLES = [("train_circle_even", 20), ("train_circle_even", 30)]
STAGE2_MIXES: dict = {
    "paper": STAGE2,
    "circles": STAGE2 + _EVEN_CIRCLES,
    "circles_corridor": STAGE2 + _EVEN_CIRCLES + _BLOCKED_CORRIDORS,
    "circles_dense": STAGE2 + _DENSE_CIRCLES,
    "circles_arrival": STAGE2 + _EVEN_CIRCLES + _ARRIVAL,
    "circles_dense_arrival": STAGE2 + _DENSE_CIRCLES + _ARRIVAL,
    "circles_arrival_converge": STAGE2 + _EVEN_CIRCLES + _ARRIVAL + [("train_converge", 12)] * 2,
    "circles_arrival_corridor": STAGE2 + _EVEN_CIRCLES + _ARRIVAL + _BLOCKED_CORRIDORS,
    "circles_arrival_obstacles": STAGE2 + _EVEN_CIRCLES + _ARRIVAL + [
        ("train_wall_gap", 8), ("train_cluttered", 8), ("train_narrow_room", 6)],
}

#: The fixed layouts shipped as ``config/scenarios/<file>.yaml``: (file stem, name, kwargs).
BUILTIN_FILES = [
    ("circle", "circle", {}),
    *[(f"random_eval_{k}", "random_eval", {"index": k}) for k in range(RANDOM_EVAL_COUNT)],
    ("group_swap", "group_swap", {}),
    ("group_crossing", "group_crossing", {}),
    ("corridor", "corridor", {}),
    ("heterogeneous", "heterogeneous", {}),
    ("noncooperative", "noncooperative", {}),
    ("circle100", "circle100", {}),
]


def get_generator(name: str, num_robots: Optional[int] = None, **kwargs) -> ScenarioGenerator:
    """The seeded generator of the registered scenario ``name``.

    Args:
        name: a key of :data:`SCENARIOS`.
        num_robots: robot count (None: the scenario's default, :data:`DEFAULT_NUM_ROBOTS`).
            Fixed group layouts (group_swap, group_crossing, corridor) accept only their own count;
            for ``noncooperative`` it counts the cooperative robots (2 non-cooperative ones are
            added).
        **kwargs: scenario options (``jitter``, ``index``, ``radius``, ... see the factory's doc).

    Raises:
        ValueError: unknown name (the message lists the valid ones), bad robot count or option.
    """
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; valid names: {', '.join(SCENARIOS)}")
    factory = SCENARIOS[name]
    params = inspect.signature(factory).parameters
    bad = [k for k in kwargs if k not in params or k in ("num_robots", "name")]
    if bad:
        allowed = [k for k in params if k not in ("num_robots", "name")]
        raise ValueError(f"scenario {name!r} does not take {', '.join(map(repr, bad))}; it takes: {', '.join(allowed) or 'nothing'}")
    if num_robots is not None:
        if isinstance(num_robots, bool) or not isinstance(num_robots, (int, np.integer)) or num_robots < 1:
            raise ValueError(f"num_robots: expected a positive integer, got {num_robots!r}")
        num_robots = int(num_robots)
    return factory(num_robots, **kwargs)


def stage1_generators() -> list:
    """``[random_open(20)]``: the stage-1 training set."""
    return [get_generator(name, n) for name, n in STAGE1]


def stage2_mix_entries(mix: str = "paper") -> list:
    """The ``(scenario, robots)`` groups of a stage-2 mix: a name of :data:`STAGE2_MIXES`, or
    a custom mix of entries separated by commas, each ``scenario:robots`` (training scenarios
    only, ``train_*``; repeat an entry for a second copy) or the name of a mix (its groups), e.g.
    ``"circles_arrival,train_wall_gap:8,train_blocked_corridor:6"``; spaces are ignored.

    Raises:
        ValueError: an unknown mix or scenario, a scenario that is not a training one, or a
            robot count that is not a positive integer; the message says which and what is valid.
    """
    if not isinstance(mix, str):
        raise ValueError(f"stage-2 mix: expected a string, got {mix!r}")
    if mix not in STAGE2_MIXES and ":" not in mix and "," not in mix:
        raise ValueError(f"unknown stage-2 mix {mix!r}; valid: {', '.join(STAGE2_MIXES)}, or a custom mix "
                         "'scenario:robots,scenario:robots,...' of training scenarios and mix names")
    from .conflicts import CONFLICT_GROUP

    train = [k for k, kind in SCENARIO_KIND.items() if kind == "train"] + [CONFLICT_GROUP]
    entries = []
    for item in mix.replace(" ", "").split(","):
        if item in STAGE2_MIXES:
            entries += STAGE2_MIXES[item]
            continue
        name, sep, count = item.partition(":")
        if name not in train:
            raise ValueError(f"stage-2 mix {mix!r}: {name!r} is not a training scenario or a mix; valid scenarios: "
                             f"{', '.join(train)}; mixes: {', '.join(STAGE2_MIXES)}")
        if not sep or not (count.isascii() and count.isdigit()) or int(count) < 1:
            raise ValueError(f"stage-2 mix {mix!r}: {item!r} needs a positive robot count, e.g. {name}:"
                             f"{DEFAULT_NUM_ROBOTS.get(name, 15)}")
        entries.append((name, int(count)))
    return entries


def stage2_generators(mix: str = "paper", conflict_bank: str = "") -> list:
    """The stage-2 training generators of ``mix`` (:func:`stage2_mix_entries`: a name of
    :data:`STAGE2_MIXES` or a custom ``scenario:robots,...``; ``paper``: the 7 of :data:`STAGE2`
    in order, 58 robots). A ``train_conflicts:N`` entry draws from the conflict banks
    ``conflict_bank`` (comma-separated files, ``PPOConfig.conflict_bank``;
    :class:`~drl_maca.sim.conflicts.ConflictGenerator`); a bank without such an entry, or such an
    entry without a bank, is an error."""
    from .conflicts import CONFLICT_GROUP, ConflictGenerator, split_banks

    entries = stage2_mix_entries(mix)
    wants = any(name == CONFLICT_GROUP for name, _ in entries)
    if wants and not split_banks(conflict_bank):
        raise ValueError(f"stage-2 mix {mix!r} has a {CONFLICT_GROUP} group, which draws from conflict banks: "
                         "set PPOConfig.conflict_bank (files of drl-maca conflicts)")
    if split_banks(conflict_bank) and not wants:
        raise ValueError(f"PPOConfig.conflict_bank is set ({conflict_bank!r}) but the stage-2 mix has no "
                         f"{CONFLICT_GROUP}:N group to draw from it: add one to stage2_mix, or clear conflict_bank")
    banks = {}  # one generator per group size: the banks are read once per size

    def conflicts(n):
        if n not in banks:
            banks[n] = ConflictGenerator(conflict_bank, n)
        return banks[n]

    return [conflicts(n) if name == CONFLICT_GROUP else get_generator(name, n) for name, n in entries]
