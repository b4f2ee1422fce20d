"""The batched multi-robot simulator (pure numpy/numba; never imports rclpy).

One :class:`MultiRobotSim` holds many robots in several independent *groups* (one scenario each;
groups never see or touch each other). All state lives in arrays with robots on the leading axis;
a step runs in numbered phases:

1. actions -> commands (clip to the bounds; non-cooperative robots drive themselves)
2. dynamics (exact unicycle integration over dt)
3. collisions and goals (footprint contact tests, arrival)
4. rewards (the paper's three terms, kept apart)
5. dones (terminated: arrival / collision; truncated: time limit) and outcomes
6. observations (raycast, 3-scan stack, goal in polar coordinates, velocity)
7. auto-reset of finished groups (train mode only)

Episode handling (documented choice): a robot that ends stops and stays where it is, as an
obstacle for the others (an arrived robot sits on its goal). In ``mode="train"`` a group is
re-drawn from its generator once all of its policy-driven robots have ended or its time limit has
passed; in ``mode="eval"`` nothing is reset. With ``respawn=True`` (train mode), groups whose
generator supports it (``gen.supports_respawn``, the stage-1 ``random_open``) instead re-draw
each robot alone as soon as it ends (new start and goal, its own time limit), so the group keeps
its robot density and nobody waits for the slowest robot.
"""
from __future__ import annotations

import math
from typing import NamedTuple, Sequence

import numpy as np

from . import geodesic, kernels
from .config import SimConfig
from .scenario import MAX_POLY_VERTICES, Scenario, ScenarioError
from .scenarios import _wrap

OUTCOME_NONE, OUTCOME_ARRIVED, OUTCOME_ROBOT_COLLISION, OUTCOME_OBSTACLE_COLLISION, OUTCOME_TIMEOUT = range(5)
OUTCOME_NAMES = ("none", "arrived", "robot_collision", "obstacle_collision", "timeout")
REWARD_TERMS = ("arrival", "progress", "collision", "rotation", "proximity", "keep_right")


def _noise_rng(seed) -> np.random.Generator:
    """The scan-noise stream of simulator seed ``seed`` (independent of the scenario stream)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(0x5CA7,)))


def corrupt_scans(ranges: np.ndarray, noise: float, dropout: float, range_max: float,
                  rng: np.random.Generator) -> np.ndarray:
    """A scanner's errors on exact ranges (M, beams) [m] (``SimConfig.scan_noise`` and
    ``scan_dropout``): every return (a range below ``range_max``) gets N(0, noise^2), clipped to
    [0, range_max]; then every beam reads ``range_max`` (no return) with probability
    ``dropout``. Returns a new array; ``ranges`` is not changed."""
    out = np.array(ranges, dtype=np.float64)
    if noise > 0:
        hit = out < range_max
        out[hit] = np.clip(out[hit] + rng.normal(0.0, noise, int(hit.sum())), 0.0, range_max)
    if dropout > 0:
        out[rng.random(out.shape) < dropout] = range_max
    return out


class Observation(NamedTuple):
    """Per-robot observation of the paper (Sec. IV-A), robots on the leading axis."""

    scans: np.ndarray
    """(N, frames, beams) float32 ranges [m], oldest frame first, newest last."""
    goal: np.ndarray
    """(N, 2) float32 goal in the robot's polar frame: distance [m], angle [rad] (left positive)."""
    vel: np.ndarray
    """(N, 2) float32 current velocity: last executed (v [m/s], w [rad/s])."""

    def copy(self) -> "Observation":
        return Observation(self.scans.copy(), self.goal.copy(), self.vel.copy())


class WorldState:
    """Arrays describing all robots (robots on the leading axis) and the static obstacles."""

    def __init__(self, n: int):
        self.pos = np.zeros((n, 2))
        """(N, 2) robot centres [m]."""
        self.theta = np.zeros(n)
        """(N,) headings [rad] in (-pi, pi]."""
        self.vel_cmd = np.zeros((n, 2))
        """(N, 2) last executed command (v [m/s], w [rad/s])."""
        self.goal = np.zeros((n, 2))
        """(N, 2) goal positions [m]."""
        self.start = np.zeros((n, 3))
        """(N, 3) start poses of the current episode."""
        self.shape = np.zeros(n, dtype=np.int8)
        """(N,) 0 = disc, 1 = convex polygon."""
        self.radius = np.zeros(n)
        """(N,) disc radius, or the bounding radius of a polygon footprint [m]."""
        self.poly_local = np.zeros((n, MAX_POLY_VERTICES, 2))
        """(N, V, 2) body-frame polygon vertices (ccw)."""
        self.nverts = np.zeros(n, dtype=np.int64)
        """(N,) number of polygon vertices (0 for discs)."""
        self.polyw = np.zeros((n, MAX_POLY_VERTICES, 2))
        """(N, V, 2) world-frame polygon vertices."""
        self.noncoop_speed = np.zeros(n)
        """(N,) cruise speed of non-cooperative robots [m/s] (0 for policy-driven ones)."""
        self.prev_dist = np.zeros(n)
        """(N,) distance to the goal before the last step [m]."""
        self.path_length = np.zeros(n)
        """(N,) distance travelled in the current episode [m]."""
        self.steps = np.zeros(n, dtype=np.int64)
        """(N,) steps driven in the current episode (until the robot ended)."""
        self.segments = np.zeros((0, 4))
        self.seg_start = np.zeros(1, dtype=np.int64)
        self.circles = np.zeros((0, 3))
        self.circ_start = np.zeros(1, dtype=np.int64)


class MultiRobotSim:
    """Many differential-drive robots with 2-D lasers, in independent scenario groups.

    Args:
        scenarios: one entry per group: a fixed :class:`Scenario` or a generator
            ``rng -> Scenario`` (re-drawn at every group reset). A generator must always return
            the same number of robots.
        seed: seed of the simulator's random generators (scenario draws; the scan noise of
            ``SimConfig.scan_noise`` / ``scan_dropout`` has its own stream from the same seed, so
            that noise never changes the scenarios drawn). Same seed, same trajectory, bit for
            bit.
        mode: ``"train"`` (auto-reset finished groups) or ``"eval"`` (freeze ended robots).
        config: robot, laser and reward constants.
        respawn: train mode only: re-draw single robots of groups whose generator supports it
            (``supports_respawn``) as soon as they end, instead of waiting for the whole group.
    """

    def __init__(self, scenarios: Sequence, seed: int = 0, mode: str = "train", config: SimConfig | None = None,
                 respawn: bool = False):
        if mode not in ("train", "eval"):
            raise ValueError(f"mode must be 'train' or 'eval', got {mode!r}")
        if isinstance(scenarios, Scenario) or callable(scenarios):
            scenarios = [scenarios]
        scenarios = list(scenarios)
        if not scenarios:
            raise ValueError("scenarios: give at least one Scenario or scenario generator")
        for k, s in enumerate(scenarios):
            if not (isinstance(s, Scenario) or callable(s)):
                raise TypeError(f"scenarios[{k}]: expected a Scenario or a callable rng -> Scenario, got {type(s).__name__}")
        self.config = config or SimConfig()
        self.mode = mode
        self._sources = scenarios
        self.rng = np.random.default_rng(seed)
        self.noise_rng = _noise_rng(seed)
        """Generator of the scan noise (``SimConfig.scan_noise`` / ``scan_dropout``)."""
        self.beam_angles = self.config.beam_angles()
        self._beam_cos, self._beam_sin = np.cos(self.beam_angles), np.sin(self.beam_angles)
        # Draw once to learn the sizes.
        first = [self._draw(g) for g in range(len(scenarios))]
        counts = [sc.num_robots for sc in first]
        self.num_groups = len(scenarios)
        self.num_robots = int(sum(counts))
        self.grp_start = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
        self.group = np.repeat(np.arange(self.num_groups, dtype=np.int32), counts)
        self.state = WorldState(self.num_robots)
        self.scenarios: list = first
        self.group_names = [sc.name for sc in first]
        # Non-cooperative robots keep their role across episodes (a generator's contract).
        self.controlled = np.array([not r.noncooperative for sc in first for r in sc.robots], dtype=bool)
        self.active = np.zeros(self.num_robots, dtype=bool)
        self.outcome = np.zeros(self.num_robots, dtype=np.int8)
        self.group_steps = np.zeros(self.num_groups, dtype=np.int64)
        self.group_limit = np.zeros(self.num_groups, dtype=np.int64)
        self.robot_limit = np.zeros(self.num_robots, dtype=np.int64)
        """(N,) time limit [steps] of each robot's current episode (the group's, or its own
        after a respawn)."""
        self.respawn_group = np.array(
            [mode == "train" and bool(respawn) and bool(getattr(src, "supports_respawn", False))
             for src in scenarios], dtype=bool)
        """(G,) groups whose robots are re-drawn one at a time (see ``respawn``)."""
        self._respawn_robot = self.respawn_group[self.group] & self.controlled
        n, cfg = self.num_robots, self.config
        self._scan_new = np.zeros((n, cfg.num_beams), dtype=np.float64)
        self._no_rows = np.zeros(n, dtype=bool)
        self._hit_robot = np.zeros(n, dtype=bool)
        self._hit_obst = np.zeros(n, dtype=bool)
        # geodesic progress (SimConfig.progress): one grid per group with obstacles, one
        # distance field per robot; NaN path distances = the straight line
        self._geo = cfg.progress == "geodesic"
        self._path_dist = np.full(n, np.nan)
        self._geo_cells: list = [None] * self.num_groups  # (H, W) blocked cells of each group's grid
        self._geo_shapes = np.zeros((self.num_groups, 2), dtype=np.int64)
        self._geo_origins = np.zeros((self.num_groups, 2))
        self._geo_res = np.ones(self.num_groups)
        self._geo_blocked = np.zeros(0, dtype=np.bool_)
        self._geo_blocked_start = np.zeros(self.num_groups, dtype=np.int64)
        self._geo_fields = np.zeros((n, 0))
        self.episode_counts = np.zeros((self.num_groups, len(OUTCOME_NAMES)), dtype=np.int64)
        """(G, 5) cumulative outcome counts per group (columns as OUTCOME_NAMES)."""
        self._pending = first
        self._obs = None

    # ------------------------------------------------------------------ scenario handling
    def _draw(self, g: int) -> Scenario:
        src = self._sources[g]
        sc = src if isinstance(src, Scenario) else src(self.rng)
        if not isinstance(sc, Scenario):
            raise TypeError(f"scenario generator {g} returned {type(sc).__name__}, expected Scenario")
        return sc

    def _load_group(self, g: int, sc: Scenario) -> None:
        lo, hi = int(self.grp_start[g]), int(self.grp_start[g + 1])
        if sc.num_robots != hi - lo:
            raise ScenarioError(
                f"group {g} ({sc.name}): generator returned {sc.num_robots} robots, expected {hi - lo}; "
                "a generator must keep its robot count"
            )
        st = self.state
        for k, r in enumerate(sc.robots):
            i = lo + k
            st.pos[i] = r.start[:2]
            st.theta[i] = math.atan2(math.sin(r.start[2]), math.cos(r.start[2]))
            st.start[i] = (r.start[0], r.start[1], st.theta[i])
            st.goal[i] = r.goal
            poly = r.polygon()
            if poly is None:
                st.shape[i], st.radius[i], st.nverts[i] = 0, r.radius, 0
            else:
                st.shape[i], st.nverts[i] = 1, len(poly)
                st.poly_local[i, : len(poly)] = poly
                st.radius[i] = r.bounding_radius()
            if self.controlled[i] == r.noncooperative:
                raise ScenarioError(f"group {g} ({sc.name}): robots[{k}] changed between cooperative and "
                                    "non-cooperative across episodes; a generator must keep each robot's role")
            st.noncoop_speed[i] = r.speed if r.noncooperative else 0.0
            if r.noncooperative:  # drive straight at the goal
                st.theta[i] = math.atan2(r.goal[1] - r.start[1], r.goal[0] - r.start[0])
        st.vel_cmd[lo:hi] = 0.0
        st.path_length[lo:hi] = 0.0
        st.steps[lo:hi] = 0
        st.prev_dist[lo:hi] = np.hypot(*(st.goal[lo:hi] - st.pos[lo:hi]).T)
        if self._geo:
            self._geo_load(g, sc)
        self.active[lo:hi] = True
        self.outcome[lo:hi] = OUTCOME_NONE
        self.group_steps[g] = 0
        self.group_limit[g] = int(math.ceil(sc.time_limit / self.config.dt - 1e-9))
        self.robot_limit[lo:hi] = self.group_limit[g]
        self.scenarios[g] = sc

    def _respawn(self, i: int) -> bool:
        """Re-draw robot ``i`` alone (respawn groups); False if its generator found no free spot."""
        g = int(self.group[i])
        lo, hi = int(self.grp_start[g]), int(self.grp_start[g + 1])
        st = self.state
        got = self._sources[g].respawn(self.rng, i - lo, st.pos[lo:hi], st.goal[lo:hi])
        if got is None:
            return False
        start, goal, limit = got
        st.pos[i] = start[:2]
        st.theta[i] = math.atan2(math.sin(start[2]), math.cos(start[2]))
        st.start[i] = (start[0], start[1], st.theta[i])
        st.goal[i] = goal
        st.vel_cmd[i] = 0.0
        st.path_length[i] = 0.0
        st.steps[i] = 0
        st.prev_dist[i] = math.hypot(goal[0] - start[0], goal[1] - start[1])
        if self._geo and self._geo_cells[g] is not None:
            self._geo_robot(g, i)
        self.active[i] = True
        self.outcome[i] = OUTCOME_NONE
        self.robot_limit[i] = int(math.ceil(limit / self.config.dt - 1e-9))
        return True

    def _geo_load(self, g: int, sc: Scenario) -> None:
        """Geodesic progress: the grid of group ``g``'s new scenario and its robots' fields
        (none for a scenario without walls or obstacles: the straight line is the shortest)."""
        lo, hi = int(self.grp_start[g]), int(self.grp_start[g + 1])
        st = self.state
        segs, circs = sc.all_segments(), sc.circles
        if not len(segs) and not len(circs):
            grid = None
            self._geo_shapes[g] = 0
        else:
            points = np.concatenate([st.pos[lo:hi], st.goal[lo:hi]], axis=0)
            grid = geodesic.grid_for(segs, circs, points, resolution=self.config.geodesic_resolution,
                                     clearance=float(st.radius[lo:hi].max()))
            self._geo_shapes[g] = grid.blocked.shape
            self._geo_origins[g] = grid.origin
            self._geo_res[g] = grid.res
            cells = grid.blocked.size
            if cells > self._geo_fields.shape[1]:
                grown = np.full((self.num_robots, cells), np.inf)
                grown[:, :self._geo_fields.shape[1]] = self._geo_fields
                self._geo_fields = grown
        self._geo_cells[g] = None if grid is None else grid.blocked
        parts = [np.zeros(0, dtype=np.bool_) if b is None else b.ravel() for b in self._geo_cells]
        self._geo_blocked = np.ascontiguousarray(np.concatenate(parts))
        self._geo_blocked_start = np.concatenate([[0], np.cumsum([len(p) for p in parts])[:-1]]).astype(np.int64)
        self._path_dist[lo:hi] = np.nan
        if grid is not None:
            for i in range(lo, hi):
                self._geo_robot(g, i)

    def geodesic_grid(self, g: int):
        """The :class:`~drl_maca.sim.geodesic.GeodesicGrid` of group ``g`` (None: no obstacles,
        or straight-line progress). The simulator keeps its parts as arrays (checkpointable)."""
        if not self._geo or self._geo_cells[g] is None:
            return None
        return geodesic.GeodesicGrid(self._geo_origins[g].copy(), float(self._geo_res[g]), self._geo_cells[g])

    def geodesic_field(self, i: int):
        """Robot ``i``'s (H, W) distance field [m] to its goal (None as :meth:`geodesic_grid`)."""
        cells = self._geo_cells[int(self.group[i])] if self._geo else None
        return None if cells is None else self._geo_fields[i, :cells.size].reshape(cells.shape)

    def _geo_robot(self, g: int, i: int) -> None:
        """Robot ``i``'s distance field to its goal and its geodesic distance now (prev_dist)."""
        grid, st = self.geodesic_grid(g), self.state
        field = geodesic.distance_field(grid, st.goal[i])
        self._geo_fields[i, :field.size] = field.ravel()
        st.prev_dist[i] = self._path_dist[i] = geodesic.geodesic_distance(grid, field, st.pos[i], st.goal[i])

    def _rebuild_obstacles(self) -> None:
        segs = [sc.all_segments() for sc in self.scenarios]
        circs = [sc.circles for sc in self.scenarios]
        st = self.state
        st.segments = np.ascontiguousarray(np.concatenate(segs, axis=0).reshape(-1, 4), dtype=np.float64)
        st.seg_start = np.concatenate([[0], np.cumsum([len(s) for s in segs])]).astype(np.int64)
        st.circles = np.ascontiguousarray(np.concatenate(circs, axis=0).reshape(-1, 3), dtype=np.float64)
        st.circ_start = np.concatenate([[0], np.cumsum([len(c) for c in circs])]).astype(np.int64)

    # ------------------------------------------------------------------ public API
    def reset(self, seed: int | None = None) -> Observation:
        """Start a new episode in every group; returns the first observation."""
        if seed is not None:
            self.rng = np.random.default_rng(seed)
            self.noise_rng = _noise_rng(seed)
            self._pending = None
        draws = self._pending if self._pending is not None else [self._draw(g) for g in range(self.num_groups)]
        self._pending = None
        for g, sc in enumerate(draws):
            self._load_group(g, sc)
        self._rebuild_obstacles()
        self._update_footprints()
        rows = np.ones(self.num_robots, dtype=bool)
        self._observe(rows, fresh=rows)
        return self._obs

    @property
    def all_done(self) -> bool:
        """True when no robot acts any more (eval mode: the episode is over)."""
        return not bool(np.any(self.active & self.controlled))

    def step(self, actions: np.ndarray):
        """Advance every group by one control period; see docs/sim_api.md for the returns."""
        if self._obs is None:
            raise RuntimeError("call reset() before step()")
        cfg, st, n = self.config, self.state, self.num_robots
        actions = np.ascontiguousarray(actions, dtype=np.float64)
        if actions.shape != (n, 2):
            raise ValueError(f"actions: expected shape ({n}, 2) (v, w per robot), got {actions.shape}")
        acting = self.active.copy()
        driven = acting & self.controlled
        bad = driven & ~np.all(np.isfinite(actions), axis=1)
        if np.any(bad):
            idx = np.flatnonzero(bad)
            raise ValueError(f"actions: non-finite (NaN/inf) command for robots {idx[:10].tolist()}; "
                             "every active robot needs a finite (v, w)")

        # 1-2. actions -> commands, dynamics
        cmd = np.empty((n, 2))
        kernels.dynamics_phase(actions, acting, self.controlled, st.noncoop_speed, cfg.v_max, cfg.w_max,
                               cfg.dt, st.pos, st.theta, st.vel_cmd, st.path_length, st.steps, cmd)
        self._update_footprints()

        # 3. collisions (footprint contacts; frozen robots are obstacles too)
        kernels.contacts(acting, st.pos, st.shape, st.radius, st.polyw, st.nverts, self.group,
                         self.grp_start, st.segments, st.seg_start, st.circles, st.circ_start,
                         self._hit_robot, self._hit_obst)

        # 4-5. goals, rewards, dones
        self.group_steps += 1
        group_up = (self.group_steps >= self.group_limit) & ~self.respawn_group
        time_up = group_up[self.group] | (st.steps >= self.robot_limit)
        if self._geo:
            rows = np.flatnonzero(acting & (self._geo_shapes[self.group, 0] > 0))
            geodesic.lookup_many(rows, self.group, self._geo_blocked, self._geo_blocked_start, self._geo_shapes,
                                 self._geo_origins, self._geo_res, self._geo_fields, st.pos, st.goal,
                                 self._path_dist)
        terms = {k: np.empty(n, dtype=np.float32) for k in REWARD_TERMS}
        reward = np.empty(n, dtype=np.float32)
        terminated = np.empty(n, dtype=bool)
        truncated = np.empty(n, dtype=bool)
        outcome = np.empty(n, dtype=np.int8)
        kernels.reward_phase(acting, self.controlled, st.pos, st.goal, st.prev_dist, cmd,
                             self._hit_robot, self._hit_obst, time_up, cfg.arrival_radius,
                             cfg.r_arrival, cfg.w_g, cfg.r_collision, cfg.w_w, cfg.w_threshold,
                             terms["arrival"], terms["progress"], terms["collision"], terms["rotation"],
                             reward, terminated, truncated, outcome, self._path_dist)
        ended = terminated | truncated
        self.outcome[ended] = outcome[ended]
        self.active &= ~ended
        counted = ended & self.controlled
        if np.any(counted):
            np.add.at(self.episode_counts, (self.group[counted], outcome[counted]), 1)

        # 6. observations (robots that acted this step; frozen rows keep their last observation)
        self._observe(acting, fresh=None)
        obs = self._obs

        # 6b. proximity penalty from the new scans (SimConfig.w_proximity; 0 = off, the paper)
        if cfg.w_proximity < 0:
            kernels.proximity_phase(driven, self._scan_new, st.radius, cfg.laser_offset,
                                    self._beam_cos, self._beam_sin, cfg.proximity_margin,
                                    cfg.w_proximity, terms["proximity"], reward)
        else:
            terms["proximity"][:] = 0.0

        # 6c. keep-right penalty (SimConfig.w_keep_right; 0 = off, the paper): driving to the
        # left of the goal's bearing, in proportion to the commanded speed
        terms["keep_right"][:] = 0.0
        if cfg.w_keep_right < 0:
            rows = np.flatnonzero(driven)
            d = st.goal[rows] - st.pos[rows]
            a = _wrap(st.theta[rows] - np.arctan2(d[:, 1], d[:, 0]))
            pen = cfg.w_keep_right * (cmd[rows, 0] / cfg.v_max) * np.clip(a, 0.0, 0.5 * np.pi)
            terms["keep_right"][rows] = pen
            reward[rows] += pen.astype(np.float32)
        info = {
            "valid": driven,
            "outcome": np.where(self.controlled, outcome, OUTCOME_NONE).astype(np.int8),
            "reward_terms": terms,
            "final_obs": obs,
            "reset_groups": np.zeros(0, dtype=np.int64),
        }

        # 7. auto-reset (train mode): single robots of respawn groups, then finished groups
        info["reset_robots"] = np.zeros(0, dtype=np.int64)
        if self.mode == "train":
            rows = np.zeros(n, dtype=bool)
            redo = np.flatnonzero(self._respawn_robot & ~self.active)
            if len(redo):
                info["final_obs"] = obs.copy()
                done = [i for i in redo.tolist() if self._respawn(i)]
                rows[done] = True
                info["reset_robots"] = np.asarray(done, dtype=np.int64)
            busy = self.respawn_group.copy()  # respawn groups never finish as a whole
            np.logical_or.at(busy, self.group, self.active & self.controlled)
            finished = np.flatnonzero(~busy | ((self.group_steps >= self.group_limit) & ~self.respawn_group))
            if len(finished):
                if not len(redo):
                    info["final_obs"] = obs.copy()
                for g in finished:
                    self._load_group(int(g), self._draw(int(g)))
                    rows[self.grp_start[g]:self.grp_start[g + 1]] = True
                self._rebuild_obstacles()
                info["reset_groups"] = finished.astype(np.int64)
            if rows.any():
                self._update_footprints()
                self._observe(rows, fresh=rows)
        return self._obs, reward, terminated & self.controlled, truncated & self.controlled, info

    # ------------------------------------------------------------------ internals
    def _update_footprints(self) -> None:
        st = self.state
        kernels.transform_polygons(st.pos, st.theta, st.shape, st.poly_local, st.nverts, st.polyw)

    def laser_origin(self):
        """(N, 2) laser positions [m] and (N,) headings [rad]."""
        st, off = self.state, self.config.laser_offset
        c, s = np.cos(st.theta), np.sin(st.theta)
        return np.stack([st.pos[:, 0] + off * c, st.pos[:, 1] + off * s], axis=1), st.theta

    def _observe(self, rows: np.ndarray, fresh: np.ndarray | None) -> None:
        """Recompute the observation rows in ``rows``; ``fresh`` rows restart their scan stack.

        A new Observation is built each time (returned arrays are never mutated later)."""
        cfg, st = self.config, self.state
        kernels.raycast(cfg.laser_offset, st.theta, rows, st.pos, st.shape, st.radius,
                        st.polyw, st.nverts, self.group, self.grp_start, st.segments, st.seg_start,
                        st.circles, st.circ_start, self.beam_angles[0], cfg.angle_increment,
                        cfg.range_max, self._scan_new)
        if cfg.scan_noise > 0 or cfg.scan_dropout > 0:
            self._scan_new[rows] = corrupt_scans(self._scan_new[rows], cfg.scan_noise,
                                                 cfg.scan_dropout, cfg.range_max, self.noise_rng)
        n = self.num_robots
        old = self._obs
        if old is None:
            old_scans = np.zeros((n, cfg.frames, cfg.num_beams), dtype=np.float32)
            goal = np.zeros((n, 2), dtype=np.float32)
        else:
            old_scans = old.scans
            goal = old.goal.copy()
        scans = np.empty((n, cfg.frames, cfg.num_beams), dtype=np.float32)
        vel = np.empty((n, 2), dtype=np.float32)
        if fresh is None:
            fresh = self._no_rows
        kernels.observe_phase(rows, fresh, self._scan_new, old_scans, scans, st.pos, st.theta,
                              st.goal, st.vel_cmd, goal, vel)
        self._obs = Observation(scans, goal, vel)

    def robot_state(self) -> dict:
        """Copies of the ground-truth arrays (for baselines, metrics, recording)."""
        st = self.state
        return {"pos": st.pos.copy(), "theta": st.theta.copy(), "vel": st.vel_cmd.copy(),
                "goal": st.goal.copy(), "radius": st.radius.copy(), "active": self.active.copy(),
                "controlled": self.controlled.copy(), "outcome": self.outcome.copy(),
                "group": self.group.copy()}
