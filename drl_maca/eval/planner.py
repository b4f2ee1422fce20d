"""Privileged lookahead planners on top of a controller: teachers and measures, not controllers.

:class:`LookaheadPlanner` (``planner:DIR``) for the corridor family, :class:`YieldPlanner`
(``yield:DIR``, session 36) for conflicts of any kind in any layout.

The corridor planner. Not a deployable controller and not in the paper: it reads every robot's
true state and steps *copies of the simulator* to look ahead, which no robot can do. It exists
to show what a
teacher for the corridor family has to do (session 33, ``docs/experiments.md``): the learned
policy keeps to the left of oncoming robots, so a robot whose lane runs into a block on the
wall to its left must cross into the other flow's half, and the policy alone drives into the
block's corner there (the evaluation corridor's robots 2 and 3).

Every ``replan_every`` steps the planner rolls the whole simulator forward ``horizon`` steps
with every robot on the inner controller (plus the plans already made). For each robot that
collides in that rollout and has a block ahead in its lane (:func:`block_ahead`), it tries the
plans "stand still for ``wait`` steps, then drive to the passage point beside the block
(:func:`pursue_action`), then the inner controller again", for every wait, top speed and
extra clearance of :class:`PlannerParams` in that order, and keeps the first with which nobody
collides over the horizon (else the one whose first collision comes latest, if later than
without a plan). A robot keeps its plan until it has passed the block's middle.

Use: ``drl-maca eval --policy planner:models/stage2 ...`` (``planner:`` + any model directory;
``--shield`` applies to the inner policy). The corridor family's layouts only: corridors along
x, blocks as the scenario's polygons, the corridor's centre line at y = 0 (``corridor``,
``train_blocked_corridor``, ``train_lane_block``, ``train_squeeze_corridor`` and their mirror
images; the groups whose scenario name contains one of ``PlannerParams.scenarios``); every other
robot drives on its inner controller alone.
"""
from __future__ import annotations

import copy
import itertools
from dataclasses import asdict, dataclass
from typing import Optional, Tuple

import numpy as np

from .policies import Controller, GroundTruth
from .runner import check_count

#: ``--policy`` prefix of the corridor planner (``planner:MODEL_DIR``).
PLANNER_PREFIX = "planner:"
#: ``--policy`` prefix of the conflict planner (``yield:MODEL_DIR``, :class:`YieldPlanner`).
YIELD_PREFIX = "yield:"


def planner_kind(spec: str) -> Optional[str]:
    """``"planner"`` for a ``planner:MODEL_DIR`` policy spec, ``"yield"`` for ``yield:MODEL_DIR``,
    else None."""
    key = str(spec).strip().lower()
    for prefix in (PLANNER_PREFIX, YIELD_PREFIX):
        if key.startswith(prefix):
            return prefix[:-1]
    return None


def planner_model(spec: str) -> Optional[str]:
    """The model directory of a ``planner:MODEL_DIR`` or ``yield:MODEL_DIR`` policy spec, else
    None."""
    kind = planner_kind(spec)
    return None if kind is None else str(spec).strip()[len(kind) + 1:].strip()


@dataclass(frozen=True)
class PlannerParams:
    """Settings of :class:`LookaheadPlanner` (the defaults are session 33's probe)."""

    horizon: int = 100
    """Steps of every lookahead rollout (10 s at the paper's 0.1 s step)."""
    replan_every: int = 5
    """Steps between two lookaheads."""
    lookahead: float = 1.5
    """A block counts when its near face is less than this far ahead of the robot's centre [m]
    (and at most 0.3 m behind it)."""
    margin: float = 0.05
    """Extra half-width of the robot's lane when testing whether a block stands in it [m]."""
    clearance: float = 0.2
    """Gap between the robot's disc and the block's inner edge at the passage point [m]."""
    waits: Tuple[int, ...] = (0, 10, 20, 30, 50, 80)
    """Standing times tried before driving to the passage point [steps], shortest first."""
    speeds: Tuple[float, ...] = (0.6, 0.9)
    """Top speeds of the drive to the passage point [m/s]."""
    offsets: Tuple[float, ...] = (0.0, 0.1)
    """Extra clearance tried for the passage point, towards the corridor's centre [m]."""
    scenarios: Tuple[str, ...] = ("corridor", "lane_block")
    """The planner plans for the robots of the groups whose scenario name contains one of these
    (the corridor family's layouts: corridors along x, the centre line at y = 0); the robots of
    every other group drive on the inner controller alone."""

    def __post_init__(self):
        for key in ("horizon", "replan_every"):
            check_count(f"PlannerParams.{key}", getattr(self, key))
        for key in ("lookahead", "margin", "clearance"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v >= 0):
                raise ValueError(f"PlannerParams.{key} must be a finite length >= 0 m, got {v!r}")
        if not self.waits or any(int(w) != w or w < 0 for w in self.waits):
            raise ValueError(f"PlannerParams.waits must be non-negative step counts, got {self.waits!r}")
        if not self.speeds or any(not (s > 0) for s in self.speeds):
            raise ValueError(f"PlannerParams.speeds must be speeds > 0 m/s, got {self.speeds!r}")
        if not self.offsets or any(not (o >= 0) for o in self.offsets):
            raise ValueError(f"PlannerParams.offsets must be lengths >= 0 m, got {self.offsets!r}")
        if isinstance(self.scenarios, str) or not all(isinstance(n, str) and n for n in self.scenarios):
            raise ValueError(f"PlannerParams.scenarios must be a tuple of non-empty names, got {self.scenarios!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def block_ahead(pos, goal, radius: float, polygons, lookahead: float = 1.5, margin: float = 0.05,
                clearance: float = 0.2) -> Optional[Tuple[np.ndarray, float]]:
    """The nearest block in a robot's lane along the corridor, as ``(passage point, direction)``.

    The robot drives along x towards its goal (``direction`` +1 or -1). A polygon is a block in
    its lane when the face it meets first (its x-extent's near end) lies between 0.3 m behind
    and ``lookahead`` m ahead of the robot's centre and its y-extent overlaps the robot's disc
    widened by ``margin``. The passage point is beside the block's middle: x the middle of its
    x-extent, y its inner edge (the one nearer the corridor's centre line y = 0) moved
    ``radius + clearance`` further towards the centre. None where no polygon is in the lane.
    """
    x, y = float(pos[0]), float(pos[1])
    d = 1.0 if float(goal[0]) >= x else -1.0
    best = None
    for p in polygons:
        p = np.asarray(p, dtype=np.float64).reshape(-1, 2)
        x0, x1, y0, y1 = p[:, 0].min(), p[:, 0].max(), p[:, 1].min(), p[:, 1].max()
        gap = ((x0 if d > 0 else x1) - x) * d
        if -0.3 < gap < lookahead and y + radius + margin > y0 and y - radius - margin < y1:
            if best is None or gap < best[0]:
                upper = 0.5 * (y0 + y1) > 0
                ypass = (y0 - radius - clearance) if upper else (y1 + radius + clearance)
                best = (gap, np.array([0.5 * (x0 + x1), ypass]))
    return None if best is None else (best[1], d)


def pursue_action(pos, theta: float, point, speed: float, w_max: float = 1.0) -> np.ndarray:
    """``(v, w)`` towards ``point``: ``w = clip(2 a, -w_max, w_max)`` and
    ``v = speed * max(cos a, 0)^2``, ``a`` the point's bearing from the heading (slow while
    turning, standing while the point is beside or behind)."""
    dx, dy = float(point[0]) - float(pos[0]), float(point[1]) - float(pos[1])
    a = (np.arctan2(dy, dx) - float(theta) + np.pi) % (2.0 * np.pi) - np.pi
    return np.array([speed * max(np.cos(a), 0.0) ** 2, float(np.clip(2.0 * a, -w_max, w_max))])


class LookaheadPlanner(Controller):
    """The planner of this module around ``inner`` (a :class:`~drl_maca.eval.policies.Controller`,
    normally a learned policy); ``params`` a :class:`PlannerParams`."""

    def __init__(self, inner: Controller, params: Optional[PlannerParams] = None):
        self.inner = inner
        self.params = params or PlannerParams()
        self.name = f"{inner.name}+planner"
        self.sim = None
        #: robot -> (step it starts to drive, passage point, direction, top speed)
        self.plans: dict = {}
        self.t = 0
        #: plans made in this episode (for reports and tests)
        self.plans_made = 0
        #: (N,) bool: the robots a plan drove (stood or steered) in the last :meth:`act`
        self.planned = np.zeros(0, dtype=bool)

    @property
    def frames(self):
        return getattr(self.inner, "frames", None)

    @property
    def sim_laser(self):
        return getattr(self.inner, "sim_laser", None)

    def reset(self, sim, seed: int = 0) -> None:
        self.inner.reset(sim, seed)
        self.sim = sim
        self.plans = {}
        self.t = 0
        self.plans_made = 0
        self.planned = np.zeros(sim.num_robots, dtype=bool)

    def _apply(self, act: np.ndarray, t: int, plans: dict, st: GroundTruth, driven=None) -> np.ndarray:
        """``act`` with the plans' actions in place; ``driven`` (N,) bool, if given, marks the
        robots a plan drove."""
        for i, (t_go, point, d, speed) in plans.items():
            if not st.active[i]:
                continue
            if t < t_go:
                act[i] = 0.0
            elif (st.pos[i, 0] - point[0]) * d < 0:  # not past the block's middle yet
                act[i] = pursue_action(st.pos[i], st.theta[i], point, speed, st.w_max)
            else:
                continue
            if driven is not None:
                driven[i] = True
        return act

    def _rollout(self, obs, plans: dict) -> dict:
        """Robot -> step of its first collision in a rollout of a copy of the simulator (the inner
        controller itself acts on the copy's observations: a stochastic policy's stream advances)."""
        sim = copy.deepcopy(self.sim)
        hit = {}
        for s in range(self.params.horizon):
            if sim.all_done:
                break
            st = GroundTruth.from_sim(sim)
            obs, *_ = sim.step(self._apply(self.inner.act(obs, st), self.t + s, plans, st))
            for i in np.flatnonzero(np.isin(sim.outcome, (2, 3))).tolist():
                hit.setdefault(i, s)
        return hit

    def _plan(self, obs, state: GroundTruth) -> None:
        p = self.params
        self.plans = {i: pl for i, pl in self.plans.items() if state.active[i]}
        names = [sc.name for sc in state.scenarios]
        planning = np.array([any(n in name for n in p.scenarios) for name in names], dtype=bool)
        if not planning[np.asarray(state.group)[state.active & state.controlled]].any():
            return  # nobody to plan for: no look-ahead
        hits = {i: s for i, s in self._rollout(obs, self.plans).items() if state.active[i]}
        for i in sorted(hits):
            if i in self.plans:
                continue
            if not planning[int(state.group[i])]:
                continue
            sc = state.scenarios[int(state.group[i])]
            found = block_ahead(state.pos[i], state.goal[i], float(state.radius[i]), sc.polygons,
                                p.lookahead, p.margin, p.clearance)
            if found is None:
                continue
            point, d = found
            best, best_s = None, hits[i]
            for wait, speed, off in itertools.product(p.waits, p.speeds, p.offsets):
                pt = point + np.array([0.0, -off if point[1] > 0 else off])
                plan = (self.t + int(wait), pt, d, float(speed))
                h = [s for j, s in self._rollout(obs, {**self.plans, i: plan}).items() if state.active[j]]
                first = min(h) if h else p.horizon
                if first > best_s:
                    best, best_s = plan, first
                if not h:  # nobody collides: the first such plan is taken
                    break
            if best is not None:
                self.plans[i] = best
                self.plans_made += 1

    def act(self, obs, state: GroundTruth) -> np.ndarray:
        if self.t % self.params.replan_every == 0:
            self._plan(obs, state)
        self.planned = np.zeros(len(state.active), dtype=bool)
        act = self._apply(np.asarray(self.inner.act(obs, state), dtype=np.float64), self.t, self.plans, state,
                          self.planned)
        self.t += 1
        return act

    def demonstrated(self, state: GroundTruth) -> np.ndarray:
        """The robots a plan drove in the last :meth:`act` (the planner's own decisions; every
        other robot drove on the inner controller)."""
        return self.planned & state.active & state.controlled

    def settings(self) -> dict:
        return {**self.inner.settings(), "name": self.name, "planner": self.params.to_dict()}


@dataclass(frozen=True)
class YieldParams:
    """Settings of :class:`YieldPlanner` (the defaults are session 36's probe)."""

    horizon: int = 60
    """Steps of every lookahead rollout (6 s at the paper's 0.1 s step)."""
    replan_every: int = 5
    """Steps between two lookaheads."""
    react_within: int = 40
    """A robot gets a plan only when its first collision in the rollout comes within this many
    steps (a later one is left to a later lookahead, when the situation is clearer)."""
    holds: Tuple[Tuple[int, float, float], ...] = (
        (10, 0.0, 0.0), (20, 0.0, 0.0), (10, 1.0, 0.6), (10, 1.0, -0.6), (30, 0.0, 0.0),
        (20, 0.5, 0.0), (50, 0.0, 0.0))
    """The plans tried, in order: ``(steps, speed scale, turn offset [rad/s])``, i.e. for that
    many steps the inner controller's ``v`` times the scale and its ``w`` plus the offset
    (clipped to the robot's limit); then the inner controller again."""

    def __post_init__(self):
        for key in ("horizon", "replan_every", "react_within"):
            check_count(f"YieldParams.{key}", getattr(self, key))
        try:
            ok = bool(self.holds) and all(len(h) == 3 and int(h[0]) == h[0] and h[0] >= 1 and 0.0 <= h[1] <= 1.0
                                          and np.isfinite(h[2]) for h in self.holds)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ValueError("YieldParams.holds must be (steps >= 1, speed scale in [0, 1], finite turn "
                             f"offset) triples, got {self.holds!r}")

    def to_dict(self) -> dict:
        return asdict(self)


class YieldPlanner(LookaheadPlanner):
    """A privileged look-ahead planner for conflicts of any kind, around ``inner``.

    Like :class:`LookaheadPlanner` it reads the true state and rolls copies of the simulator
    ``horizon`` steps ahead with every robot on the inner controller and the plans already made,
    every ``replan_every`` steps; unlike it, it plans for every robot that collides in that
    rollout within ``react_within`` steps (with a robot or an obstacle, in any layout), soonest
    first. A plan modulates the robot's own policy for a while (:attr:`YieldParams.holds`:
    stand, slow down, or turn harder left or right), the first with which nobody collides over
    the horizon, else the one whose first collision comes latest (if later than without a
    plan); the planning stops as soon as a rollout with the plans made is collision-free. Not a
    deployable controller: a teacher (``drl-maca demos --policy yield:DIR``) and a measure of
    what the policy lacks where it collides."""

    def __init__(self, inner: Controller, params: Optional[YieldParams] = None):
        super().__init__(inner)
        self.params = params or YieldParams()
        self.name = f"{inner.name}+yield"
        #: robot -> (first step, end step, speed scale, turn offset)
        self.plans: dict = {}

    def _apply(self, act: np.ndarray, t: int, plans: dict, st: GroundTruth, driven=None) -> np.ndarray:
        for i, (t0, t_end, scale, dw) in plans.items():
            if st.active[i] and t0 <= t < t_end:
                act[i, 0] = act[i, 0] * scale
                act[i, 1] = float(np.clip(act[i, 1] + dw, -st.w_max, st.w_max))
                if driven is not None:
                    driven[i] = True
        return act

    def _plan(self, obs, state: GroundTruth) -> None:
        p = self.params
        self.plans = {i: pl for i, pl in self.plans.items() if state.active[i] and pl[1] > self.t}
        hits = {i: s for i, s in self._rollout(obs, self.plans).items() if state.active[i]}
        for i in sorted(hits, key=lambda j: (hits[j], j)):
            if i in self.plans or not state.controlled[i] or hits[i] > p.react_within:
                continue
            best, best_s = None, hits[i]
            for steps, scale, dw in p.holds:
                plan = (self.t, self.t + int(steps), float(scale), float(dw))
                h = [s for j, s in self._rollout(obs, {**self.plans, i: plan}).items() if state.active[j]]
                first = min(h) if h else p.horizon
                if first > best_s:
                    best, best_s = plan, first
                if not h:
                    break
            if best is None:
                continue
            self.plans[i] = best
            self.plans_made += 1
            if not any(state.active[j] for j in self._rollout(obs, self.plans)):
                return  # the plans made so far clear everybody

    def settings(self) -> dict:
        return {**self.inner.settings(), "name": self.name, "yield": self.params.to_dict()}
