"""Scenario description: the plain data a simulator world is built from.

A :class:`Scenario` is one concrete episode layout (robots with start, goal and footprint,
static obstacles, a time limit). Scenario *generators* (``drl_maca.sim.scenarios``) are seeded
functions ``gen(rng) -> Scenario`` that draw a new layout for each episode; a YAML scenario file
describes one fixed layout (see ``config/scenarios/README.md``).

Everything here is plain Python / numpy and validated at construction, so that a bad layout is
rejected with a message that names the field and the problem before any simulation starts.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Optional, Sequence

import numpy as np

#: Default robot radius [m]. The paper does not state R; 0.12 m is the footprint radius of the
#: small differential-drive robots of its real-world experiments class (Turtlebot-2-like bases are
#: 0.177 m, the paper's 4 m / 512-beam laser hobby robots are ~0.12 m). Our scenarios are sized
#: for it; any radius >= MIN_RADIUS works.
DEFAULT_RADIUS = 0.12
#: Smallest footprint half-size [m] for which a 0.1 s step at 1 m/s cannot tunnel through a
#: zero-thickness wall or another robot without a contact being detected at a step end.
MIN_RADIUS = 0.05
#: Largest number of polygon vertices of a robot footprint.
MAX_POLY_VERTICES = 8

SHAPES = ("disc", "rect", "polygon")


class ScenarioError(ValueError):
    """A scenario (file or generator output) is invalid; the message names the field."""


@dataclass
class RobotSpec:
    """One robot of a scenario.

    Attributes:
        start: (x, y, theta) start pose [m, m, rad] in the scenario frame.
        goal: (x, y) goal position [m].
        shape: ``"disc"``, ``"rect"`` or ``"polygon"``.
        radius: disc radius [m] (``shape == "disc"``).
        size: (length, width) [m] of a rectangle centred on the robot, length along its heading
            (``shape == "rect"``).
        vertices: convex polygon in the body frame [m], counter-clockwise (``shape == "polygon"``).
        noncooperative: if True the robot ignores everyone and drives straight from start to
            goal at ``speed`` (the paper's non-cooperative agents); it is never controlled by a
            policy and produces no training samples.
        speed: cruise speed [m/s] of a non-cooperative robot.
    """

    start: tuple
    goal: tuple
    shape: str = "disc"
    radius: float = DEFAULT_RADIUS
    size: Optional[tuple] = None
    vertices: Optional[Sequence[Sequence[float]]] = None
    noncooperative: bool = False
    speed: float = 0.0

    def polygon(self) -> Optional[np.ndarray]:
        """Body-frame vertices (V, 2) of a non-disc footprint, counter-clockwise; None for discs."""
        if self.shape == "disc":
            return None
        if self.shape == "rect":
            length, width = self.size
            hl, hw = 0.5 * float(length), 0.5 * float(width)
            return np.array([[hl, hw], [-hl, hw], [-hl, -hw], [hl, -hw]], dtype=np.float64)
        return np.asarray(self.vertices, dtype=np.float64)

    def bounding_radius(self) -> float:
        """Radius [m] of the smallest origin-centred disc containing the footprint."""
        poly = self.polygon()
        if poly is None:
            return float(self.radius)
        return float(np.max(np.hypot(poly[:, 0], poly[:, 1])))

    def inner_radius(self) -> float:
        """Radius [m] of the largest origin-centred disc inside the footprint."""
        poly = self.polygon()
        if poly is None:
            return float(self.radius)
        origin = np.zeros(2)
        if not _point_in_polygon(origin, poly):  # centre outside its own footprint
            return 0.0
        n = len(poly)
        return float(min(_point_segment_distance(origin, poly[k], poly[(k + 1) % n]) for k in range(n)))


@dataclass
class Scenario:
    """A concrete layout: robots, static obstacles, and the episode time limit.

    Attributes:
        name: scenario name (for logs and per-scenario statistics).
        robots: the robots, in simulator order.
        segments: (M, 4) wall segments ``x0, y0, x1, y1`` [m]; polygons are given as their edges.
        circles: (K, 3) circular obstacles ``x, y, r`` [m].
        polygons: closed polygonal obstacles, each (V, 2) [m]; the simulator uses their edges
            (see :meth:`all_segments`) and validation also rejects goals inside them.
        time_limit: episode length [s]; robots still driving then are truncated (timeout).
    """

    name: str
    robots: list
    segments: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    circles: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    polygons: list = field(default_factory=list)
    time_limit: float = 60.0

    def __post_init__(self):
        self.segments = np.asarray(self.segments, dtype=np.float64).reshape(-1, 4)
        self.circles = np.asarray(self.circles, dtype=np.float64).reshape(-1, 3)
        self.polygons = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in self.polygons]

    def all_segments(self) -> np.ndarray:
        """Wall segments plus the edges of every polygon obstacle, (M', 4)."""
        parts = [self.segments] + [polygon_edges(p) for p in self.polygons]
        return np.concatenate(parts, axis=0) if parts else np.zeros((0, 4))

    @property
    def num_robots(self) -> int:
        return len(self.robots)

    def validate(self) -> "Scenario":
        """Check every field; raise :class:`ScenarioError` naming the first problem found."""
        validate_scenario(self)
        return self


#: A scenario generator: a seeded function returning a fresh layout for each episode.
ScenarioGenerator = Callable[[np.random.Generator], Scenario]


def polygon_edges(vertices) -> np.ndarray:
    """Closed polygon (V, 2) -> its V edges as (V, 4) segments."""
    v = np.asarray(vertices, dtype=np.float64)
    return np.concatenate([v, np.roll(v, -1, axis=0)], axis=1)


def _point_segment_distance(p, a, b) -> float:
    ab = b - a
    denom = float(ab @ ab)
    t = 0.0 if denom == 0.0 else float(np.clip((p - a) @ ab / denom, 0.0, 1.0))
    return float(np.hypot(*(a + t * ab - p)))


def _point_in_polygon(p, poly) -> bool:
    inside = False
    n = len(poly)
    for k in range(n):
        a, b = poly[k], poly[(k + 1) % n]
        if (a[1] > p[1]) != (b[1] > p[1]):
            x = a[0] + (p[1] - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
            if p[0] < x:
                inside = not inside
    return inside


def _point_polygon_distance(p, poly) -> float:
    """Distance from p to the boundary of poly, 0 if p is inside."""
    if _point_in_polygon(p, poly):
        return 0.0
    return min(_point_segment_distance(p, poly[k], poly[(k + 1) % len(poly)]) for k in range(len(poly)))


def _finite(x) -> bool:
    try:
        return bool(np.all(np.isfinite(np.asarray(x, dtype=np.float64))))
    except (TypeError, ValueError):
        return False


def _check_vec(value, n, where):
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__"):
        raise ScenarioError(f"{where}: expected a list of {n} numbers, got {value!r}")
    if len(value) != n:
        raise ScenarioError(f"{where}: expected {n} numbers, got {len(value)} ({value!r})")
    for x in value:
        if isinstance(x, bool) or not isinstance(x, (int, float, np.integer, np.floating)):
            raise ScenarioError(f"{where}: expected numbers, got {x!r} of type {type(x).__name__}")
    if not _finite(value):
        raise ScenarioError(f"{where}: values must be finite, got {value!r}")


def validate_scenario(sc: Scenario) -> None:
    """Raise :class:`ScenarioError` if ``sc`` is not a valid layout.

    Checks types and shapes, positive footprints, that starts do not overlap each other or an
    obstacle, and that no goal lies inside (or touching) an obstacle.
    """
    if not isinstance(sc.name, str) or not sc.name:
        raise ScenarioError("name: must be a non-empty string")
    if not isinstance(sc.robots, (list, tuple)) or len(sc.robots) == 0:
        raise ScenarioError("robots: must be a non-empty list of robots")
    if isinstance(sc.time_limit, bool) or not isinstance(sc.time_limit, (int, float)) or not (
        math.isfinite(sc.time_limit) and sc.time_limit > 0
    ):
        raise ScenarioError(f"time_limit: must be a positive number of seconds, got {sc.time_limit!r}")
    if not _finite(sc.segments):
        raise ScenarioError("obstacles.segments: values must be finite")
    if not _finite(sc.circles):
        raise ScenarioError("obstacles.circles: values must be finite")
    if len(sc.circles) and np.any(sc.circles[:, 2] <= 0):
        k = int(np.argmax(sc.circles[:, 2] <= 0))
        raise ScenarioError(f"obstacles.circles[{k}]: radius must be > 0, got {sc.circles[k, 2]}")
    for i, r in enumerate(sc.robots):
        where = f"robots[{i}]"
        if not isinstance(r, RobotSpec):
            raise ScenarioError(f"{where}: expected a robot description, got {type(r).__name__}")
        _check_vec(r.start, 3, f"{where}.start")
        _check_vec(r.goal, 2, f"{where}.goal")
        if r.shape not in SHAPES:
            raise ScenarioError(f"{where}.shape: must be one of {SHAPES}, got {r.shape!r}")
        if r.shape == "disc":
            if isinstance(r.radius, bool) or not isinstance(r.radius, (int, float)) or not _finite(r.radius):
                raise ScenarioError(f"{where}.radius: expected a number, got {r.radius!r}")
            if r.radius < MIN_RADIUS:
                raise ScenarioError(f"{where}.radius: must be >= {MIN_RADIUS} m, got {r.radius}")
        elif r.shape == "rect":
            if r.size is None:
                raise ScenarioError(f"{where}.size: a rect robot needs size: [length, width]")
            _check_vec(r.size, 2, f"{where}.size")
            if min(r.size) < 2 * MIN_RADIUS:
                raise ScenarioError(f"{where}.size: both sides must be >= {2 * MIN_RADIUS} m, got {list(r.size)}")
        else:
            if r.vertices is None or len(r.vertices) < 3:
                raise ScenarioError(f"{where}.vertices: a polygon robot needs at least 3 vertices")
            if len(r.vertices) > MAX_POLY_VERTICES:
                raise ScenarioError(f"{where}.vertices: at most {MAX_POLY_VERTICES} vertices, got {len(r.vertices)}")
            for k, v in enumerate(r.vertices):
                _check_vec(v, 2, f"{where}.vertices[{k}]")
            poly = np.asarray(r.vertices, dtype=np.float64)
            if not _is_convex_ccw(poly):
                raise ScenarioError(f"{where}.vertices: polygon must be convex and counter-clockwise")
            if r.inner_radius() < MIN_RADIUS:
                raise ScenarioError(f"{where}.vertices: the polygon must contain a disc of radius {MIN_RADIUS} m around the robot centre")
        if r.noncooperative:
            if isinstance(r.speed, bool) or not isinstance(r.speed, (int, float)) or not (0 < r.speed <= 5):
                raise ScenarioError(f"{where}.speed: a non-cooperative robot needs 0 < speed <= 5 m/s, got {r.speed!r}")
    # Geometry (vectorized; the loops only run to name the first offender): starts must not
    # overlap, goals must be outside obstacles.
    starts = np.array([r.start[:2] for r in sc.robots], dtype=np.float64)
    goals = np.array([r.goal for r in sc.robots], dtype=np.float64)
    bound = np.array([r.bounding_radius() for r in sc.robots])
    inner = np.array([r.inner_radius() for r in sc.robots])
    n = len(sc.robots)
    d = np.hypot(*(starts[:, None, :] - starts[None, :, :]).transpose(2, 0, 1))
    clash = np.triu(d <= bound[:, None] + bound[None, :], k=1)
    if np.any(clash):
        i, j = (int(x) for x in np.argwhere(clash)[0])
        raise ScenarioError(
            f"robots[{j}].start: overlaps robots[{i}].start (centres {d[i, j]:.3f} m apart, "
            f"footprints need > {bound[i] + bound[j]:.3f} m)"
        )
    for k, poly in enumerate(sc.polygons):
        if len(poly) < 3 or not _finite(poly):
            raise ScenarioError(f"obstacles.polygons[{k}]: needs at least 3 finite vertices")
    for k, poly in enumerate(sc.polygons):
        for i in range(n):
            if _point_in_polygon(starts[i], poly):
                raise ScenarioError(f"robots[{i}].start: lies inside obstacles.polygons[{k}]")
            if _point_in_polygon(goals[i], poly):
                raise ScenarioError(f"robots[{i}].goal: lies inside obstacles.polygons[{k}]")
    segs = sc.all_segments()
    if len(segs):
        ds = _points_segments_distance(starts, segs)
        dg = _points_segments_distance(goals, segs)
        bad_s = ds <= bound[:, None]
        bad_g = dg <= inner[:, None]
        for i in range(n):
            if np.any(bad_s[i]):
                raise ScenarioError(f"robots[{i}].start: footprint touches obstacles.segments[{int(np.argmax(bad_s[i]))}]")
            if np.any(bad_g[i]):
                raise ScenarioError(f"robots[{i}].goal: lies on or too close to obstacles.segments[{int(np.argmax(bad_g[i]))}]")
    if len(sc.circles):
        c = sc.circles
        dcs = np.hypot(starts[:, None, 0] - c[None, :, 0], starts[:, None, 1] - c[None, :, 1])
        dcg = np.hypot(goals[:, None, 0] - c[None, :, 0], goals[:, None, 1] - c[None, :, 1])
        bad_s = dcs <= bound[:, None] + c[None, :, 2]
        bad_g = dcg <= inner[:, None] + c[None, :, 2]
        for i in range(n):
            if np.any(bad_s[i]):
                raise ScenarioError(f"robots[{i}].start: footprint touches obstacles.circles[{int(np.argmax(bad_s[i]))}]")
            if np.any(bad_g[i]):
                raise ScenarioError(f"robots[{i}].goal: lies inside or touching obstacles.circles[{int(np.argmax(bad_g[i]))}]")


def nearest_points_on_segments(p, segs: np.ndarray) -> np.ndarray:
    """(M, 2) the point of each segment (M, 4) ``x0, y0, x1, y1`` nearest to the point ``p`` (2,)."""
    p = np.asarray(p, dtype=np.float64).reshape(2)
    a, ab = segs[:, :2], segs[:, 2:] - segs[:, :2]
    denom = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.where(denom > 0, denom, 1.0), 0.0, 1.0)
    return a + t[:, None] * ab


def _points_segments_distance(points: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """(P, S) distances from each point to each segment."""
    a, b = segs[None, :, :2], segs[None, :, 2:]
    ab = b - a
    l2 = np.sum(ab * ab, axis=-1)
    ap = points[:, None, :] - a
    u = np.clip(np.sum(ap * ab, axis=-1) / np.where(l2 > 0, l2, 1.0), 0.0, 1.0)
    diff = a + u[..., None] * ab - points[:, None, :]
    return np.hypot(diff[..., 0], diff[..., 1])


def _is_convex_ccw(poly: np.ndarray) -> bool:
    n = len(poly)
    for k in range(n):
        a, b, c = poly[k], poly[(k + 1) % n], poly[(k + 2) % n]
        cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0])
        if cross <= 0:
            return False
    return True
