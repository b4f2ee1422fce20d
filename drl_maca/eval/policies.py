"""Every method the evaluation compares, behind one interface.

``Controller.reset(sim, seed)`` once per episode (after ``sim.reset``), then per step
``Controller.act(obs, state) -> actions (N, 2)`` with ``obs`` the simulator's
:class:`~drl_maca.sim.Observation` (what a robot's own sensors give) and ``state`` the
:class:`GroundTruth` (positions and velocities of everyone, what the paper gave NH-ORCA).
Rows of robots that are not driven by the controller (non-cooperative robots, robots that have
ended) are ignored by the simulator; controllers return zeros there.

* :class:`LearnedController` -- the trained policy; uses only ``obs`` (sensor level).
* :class:`NHORCAController` -- NH-ORCA (Alonso-Mora et al. 2013) on pyrvo, ground truth.
* :class:`ORCAController` -- holonomic ORCA (pyrvo's own velocity) + a heading controller.
* :class:`StraightController` -- turn to the goal and drive at full speed (the sanity floor).
* :class:`SwirlController` -- every robot on a fixed arc to its goal, all turning the same way
  (privileged, avoids nobody: a reference for the antipodal circles and a distillation teacher);
  ``swirl-replan``: the arc re-planned at every step from where the robot is.
* :class:`SwirlORCAController` -- NH-ORCA with the re-planned swirl as every robot's preferred
  velocity (privileged: the swirl where everyone swirls, avoidance of whoever does not).

:func:`make_controller` builds one from a ``--policy`` string.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from .nh_orca import (NHORCAParams, NHORCAState, ORCAGroup, circle_polygon, nh_orca_step,
                      polygon_segments, scenario_obstacles, unicycle_world_velocity)

#: the ``--policy`` names of the controllers that are not a model directory, and their names in reports
BASELINE_NAMES = {"nh-orca": "NH-ORCA", "orca": "ORCA", "straight": "Straight", "swirl": "Swirl",
                  "swirl-replan": "Swirl-replan", "swirl-orca": "Swirl-ORCA"}
BASELINES = tuple(BASELINE_NAMES)


@dataclass
class GroundTruth:
    """Ground-truth state of every robot (robots on the leading axis, world frame)."""

    pos: np.ndarray
    """(N, 2) positions [m]."""
    theta: np.ndarray
    """(N,) headings [rad]."""
    vel: np.ndarray
    """(N, 2) world-frame velocity [m/s] estimated from the last command (v, w): speed v along
    the heading advanced by half a step of rotation (collvoid's odometry model)."""
    cmd: np.ndarray
    """(N, 2) last executed command (v [m/s], w [rad/s])."""
    radius: np.ndarray
    """(N,) bounding radius of each footprint [m]."""
    goal: np.ndarray
    """(N, 2) goal positions [m]."""
    active: np.ndarray
    """(N,) bool: the robot still drives (not arrived, collided or timed out)."""
    controlled: np.ndarray
    """(N,) bool: driven by the controller (False for non-cooperative robots)."""
    group: np.ndarray
    """(N,) group (scenario) index; groups never interact."""
    scenarios: list
    """The current :class:`~drl_maca.sim.scenario.Scenario` of every group (obstacles)."""
    dt: float
    """Control period [s]."""
    v_max: float
    """Largest forward speed [m/s]."""
    w_max: float
    """Largest turning rate magnitude [rad/s]."""

    @classmethod
    def from_sim(cls, sim) -> "GroundTruth":
        st, cfg = sim.state, sim.config
        return cls(
            pos=st.pos.copy(), theta=st.theta.copy(),
            vel=unicycle_world_velocity(st.theta, st.vel_cmd[:, 0], st.vel_cmd[:, 1], cfg.dt),
            cmd=st.vel_cmd.copy(), radius=st.radius.copy(), goal=st.goal.copy(),
            active=sim.active.copy(), controlled=sim.controlled.copy(), group=sim.group.copy(),
            scenarios=list(sim.scenarios), dt=float(cfg.dt), v_max=float(cfg.v_max),
            w_max=float(cfg.w_max),
        )


class Controller:
    """Base class: ``reset(sim, seed)`` per episode, ``act(obs, state) -> (N, 2)`` per step."""

    name = "controller"

    def reset(self, sim, seed: int = 0) -> None:
        """Prepare for a new episode of ``sim`` (called right after ``sim.reset``)."""

    def act(self, obs, state: GroundTruth) -> np.ndarray:
        raise NotImplementedError

    def demonstrated(self, state: GroundTruth) -> np.ndarray:
        """(N,) bool: the robots whose last :meth:`act` action is a demonstration worth
        imitating (:mod:`drl_maca.eval.demos`); by default every active robot it drives."""
        return state.active & state.controlled

    def settings(self) -> dict:
        """Everything needed to reproduce this controller's results (stored in results.json)."""
        return {"name": self.name}


class StraightController(Controller):
    """Turn towards the goal (``w = clip(angle / T)``) and drive at ``v_max cos(angle)`` (>= 0),
    ignoring everyone. Uses only the robot's own goal observation."""

    name = "straight"

    def __init__(self, turn_time: float = 0.4):
        if not turn_time > 0:
            raise ValueError(f"turn_time must be > 0 s, got {turn_time!r}")
        self.turn_time = float(turn_time)

    def act(self, obs, state: GroundTruth) -> np.ndarray:
        from drl_maca.rl.teacher import straight_to_goal

        act = straight_to_goal(obs.goal[:, 1], state.v_max, state.w_max, self.turn_time)
        act[~(state.active & state.controlled)] = 0.0
        return act

    def settings(self) -> dict:
        return {"name": self.name, "turn_time": self.turn_time}


class SwirlController(Controller):
    """Every robot drives at full speed along the circular arc from its start to its goal that
    bulges ``h`` to its left of the straight line, following it by pure pursuit of the point
    ``lookahead`` further along (privileged: ground-truth positions; not in the paper; session
    47). It avoids nobody. Where every robot of an antipodal circle does this at once, the
    rotational symmetry keeps them apart: at any time all are at the same distance ``rho`` from
    the centre, ``2 pi / N`` apart, so neighbours are ``2 rho sin(pi / N) >= 2 h sin(pi / N)``
    apart, and ``h = max(min_offset, (2 r + margin) / (2 sin(pi / N)))`` (``r`` the group's
    largest footprint radius) keeps that gap. It is the reference of what a coordinated team
    can do on the evaluation circles (the paper's extra times), and a privileged teacher for
    ``drl-maca distill --teach-goal`` (``drl-maca demos --teacher swirl``).

    With ``replan`` (``swirl-replan``; session 48) the arc is re-planned at every step: until the
    robot passes its trip's midpoint (along the start-goal line) it follows the circle through
    where it is, the *bulge point* ``h`` left of the midpoint and its goal; after the midpoint it
    drives straight at its goal. As a teacher of states the student drove to (off the fixed arc)
    it says how to go on from there instead of how to get back onto the arc.

    :attr:`applies` says, after :meth:`reset`, whether the scenario is such a circle: every
    controlled robot of each group has its trip's midpoint within ``centre_tolerance`` of the
    group's mean midpoint, its trip's length within ``centre_tolerance`` of their mean and longer
    than ``2 h`` (elsewhere, as a teacher, it gives no labels: ``drl-maca demos`` records NaN)."""

    name = "swirl"

    def __init__(self, margin: float = 0.1, min_offset: float = 0.5, lookahead: float = 0.6,
                 centre_tolerance: float = 0.5, replan: bool = False):
        for key, val in (("margin", margin), ("min_offset", min_offset), ("lookahead", lookahead),
                         ("centre_tolerance", centre_tolerance)):
            if isinstance(val, bool) or not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ValueError(f"SwirlController {key} must be a distance > 0 [m], got {val!r}")
        if not isinstance(replan, bool):
            raise ValueError(f"SwirlController replan must be True or False, got {replan!r}")
        self.margin, self.min_offset = float(margin), float(min_offset)
        self.lookahead, self.centre_tolerance = float(lookahead), float(centre_tolerance)
        self.replan = replan
        self.name = "swirl-replan" if replan else "swirl"
        self.applies = False

    def offset(self, n: int, radius: float) -> float:
        """The arcs' bulge ``h`` [m] for ``n`` robots of footprint ``radius`` [m]."""
        gap = 2.0 * float(radius) + self.margin
        return max(self.min_offset, gap / (2.0 * math.sin(math.pi / n))) if n > 1 else self.min_offset

    def reset(self, sim, seed: int = 0) -> None:
        st = sim.state
        start, goal = st.pos.astype(np.float64), st.goal.astype(np.float64)
        n = len(start)
        self.goal, self.centre = goal.copy(), np.zeros((n, 2))
        self.arc_radius, self.direction, self.h = np.ones(n), np.zeros(n), np.zeros(n)
        self.mid, self.along, self.bulge = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2))
        applies = True
        for g in np.unique(sim.group):
            rows = np.flatnonzero((sim.group == g) & sim.controlled)
            if rows.size == 0:
                continue
            h = self.offset(rows.size, float(st.radius[rows].max()))
            chord = np.linalg.norm(goal[rows] - start[rows], axis=1)
            mid = 0.5 * (start[rows] + goal[rows])
            applies &= bool((np.linalg.norm(mid - mid.mean(0), axis=1) <= self.centre_tolerance).all()
                            and (np.abs(chord - chord.mean()) <= self.centre_tolerance).all()
                            and (chord > 2.0 * h).all())
            c = np.maximum(chord, 1e-9)
            u = (goal[rows] - start[rows]) / c[:, None]
            left = np.stack([-u[:, 1], u[:, 0]], axis=1)
            ra = (0.25 * c * c + h * h) / (2.0 * h)
            self.centre[rows] = mid - left * (ra - h)[:, None]  # the arc's centre, opposite the bulge
            self.arc_radius[rows], self.h[rows] = ra, h
            self.mid[rows], self.along[rows], self.bulge[rows] = mid, u, mid + left * h
            r0 = start[rows] - self.centre[rows]
            self.direction[rows] = np.sign(r0[:, 0] * u[:, 1] - r0[:, 1] * u[:, 0])  # about the centre
        self.applies = applies

    def replanned_aim(self, p: np.ndarray) -> np.ndarray:
        """(N, 2) pure-pursuit aims of ``replan``: ``lookahead`` along the circle through ``p``,
        the bulge point and the goal (travelling from ``p`` past the bulge point to the goal);
        the goal once past the midpoint; the bulge point where the three are (nearly) in line."""
        a, b, c = p, self.bulge, self.goal
        ab, ac = b - a, c - a
        cross = ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0]
        line = np.abs(cross) < 1e-9 + 1e-6 * np.linalg.norm(ab, axis=1) * np.linalg.norm(ac, axis=1)
        den = np.where(line, 1.0, 2.0 * cross)
        sab, sac = (ab * ab).sum(1), (ac * ac).sum(1)
        centre = a + np.stack([ac[:, 1] * sab - ab[:, 1] * sac, ab[:, 0] * sac - ac[:, 0] * sab], axis=1) / den[:, None]
        rad = np.maximum(np.linalg.norm(a - centre, axis=1), 1e-9)
        # the way round from p that meets the bulge point before the goal: clockwise where the
        # bulge point lies left of the chord p -> goal (cross < 0), counter-clockwise where right
        turn = np.where(cross < 0, -1.0, 1.0)
        ang = np.arctan2(*(a - centre).T[::-1]) + turn * self.lookahead / rad
        aim = centre + rad[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        aim[line] = b[line]
        past = ((p - self.mid) * self.along).sum(1) >= 0.0
        aim[past] = self.goal[past]
        return aim

    def aim(self, pos) -> np.ndarray:
        """(N, 2) the pure-pursuit aims of the robots at ``pos`` (N, 2): ``lookahead`` along
        their arcs (re-planned with ``replan``), their goals within ``lookahead`` of them."""
        p = np.asarray(pos, dtype=np.float64)
        if self.replan:
            aim = self.replanned_aim(p)
        else:
            r = p - self.centre
            ang = np.arctan2(r[:, 1], r[:, 0]) + self.direction * self.lookahead / self.arc_radius
            aim = self.centre + self.arc_radius[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        near = np.linalg.norm(self.goal - p, axis=1) < self.lookahead
        aim[near] = self.goal[near]
        return aim

    def act(self, obs, state: GroundTruth) -> np.ndarray:
        p = np.asarray(state.pos, dtype=np.float64)
        d = self.aim(p) - p
        bearing = (np.arctan2(d[:, 1], d[:, 0]) - state.theta + math.pi) % (2.0 * math.pi) - math.pi
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-6)
        act = np.stack([state.v_max * np.maximum(np.cos(bearing), 0.0),
                        np.clip(2.0 * state.v_max * np.sin(bearing) / dist, -state.w_max, state.w_max)], axis=1)
        act[~(state.active & state.controlled)] = 0.0
        return act

    def settings(self) -> dict:
        return {"name": self.name, "margin": self.margin, "min_offset": self.min_offset,
                "lookahead": self.lookahead, "centre_tolerance": self.centre_tolerance, "replan": self.replan}


@dataclass(frozen=True)
class SimulatedScanner:
    """A robot scanner other than the model's laser: the simulator renders this one (forward
    facing, ``offset`` ahead of the centre) and :class:`LearnedController` re-projects its scans
    to the model's laser origin (:mod:`drl_maca.sim.scan_reproject`), as ``policy_node`` does
    on a robot whose scanner sits elsewhere."""

    offset: float
    """Position ahead of the robot centre [m]."""
    fov: float = math.pi
    """Field of view [rad], centred on the heading."""
    beams: int = 512
    """Beams per scan."""

    def __post_init__(self):
        self.sim_kwargs()  # SimConfig validates the geometry and says what is wrong

    def sim_kwargs(self) -> dict:
        """The :class:`~drl_maca.sim.SimConfig` fields of this scanner."""
        from drl_maca.sim import SimConfig

        kw = {"laser_offset": float(self.offset), "fov": float(self.fov), "num_beams": self.beams}
        SimConfig(**kw)
        return kw


def add_scanner_arguments(parser, effect: str) -> None:
    """``--scanner-offset M``, ``--scanner-fov DEG``, ``--scanner-beams N`` (``drl-maca eval`` and
    ``drl-maca fleet``); ``effect`` says what the learned policies do with that scanner."""
    parser.add_argument("--scanner-offset", type=float, default=None, metavar="M",
                        help="give the simulated robots a forward scanner M metres ahead of their "
                             f"centre instead of the model's laser; {effect}")
    parser.add_argument("--scanner-fov", type=float, default=180.0, metavar="DEG",
                        help="field of view of that scanner [deg] (default 180)")
    parser.add_argument("--scanner-beams", type=int, default=512, metavar="N",
                        help="beams of that scanner (default 512)")


def add_scan_error_arguments(parser) -> None:
    """``--scan-noise M`` and ``--scan-dropout P`` (``drl-maca eval``): the errors of the
    simulated robots' scanner (``SimConfig.scan_noise`` / ``scan_dropout``), and ``--fill-gaps
    N``, the learned policies' gap filter (:func:`drl_maca.sim.scan_gaps.fill_scan_gaps`)."""
    parser.add_argument("--scan-noise", type=float, default=0.0, metavar="M",
                        help="std of Gaussian range noise on every return of the learned "
                             "policies' scans [m] (default 0: exact; the baselines use ground truth)")
    parser.add_argument("--scan-dropout", type=float, default=0.0, metavar="P",
                        help="probability that a beam of those scans reports no return "
                             "(default 0)")
    parser.add_argument("--fill-gaps", type=int, default=0, metavar="N",
                        help="the learned policies close gaps of up to N beams without a return "
                             "in a surface, as policy_node's fill_gaps (default 0: off)")


def add_shield_arguments(parser) -> None:
    """``--shield`` and ``--shield-set KEY=VALUE``: the learned policies drive through the safety
    shield (:mod:`drl_maca.rl.shield`), with these :class:`~drl_maca.rl.shield.ShieldConfig`
    settings; ``--recovery`` and ``--recovery-set KEY=VALUE``: the stall recovery before it
    (:mod:`drl_maca.rl.recovery`, :class:`~drl_maca.rl.recovery.RecoveryConfig`)."""
    parser.add_argument("--shield", action="store_true",
                        help="the learned policies' actions pass through the safety shield "
                             "(drl_maca.rl.shield; policy_node's shield parameter): never drive "
                             "into what the newest scan sees (default: the policy alone, the paper)")
    parser.add_argument("--shield-set", action="append", default=[], metavar="KEY=VALUE",
                        help="a ShieldConfig setting (horizon, min_gap, block_ratio, turn_rate, "
                             "min_closing), e.g. --shield-set horizon=0.5; implies --shield")
    parser.add_argument("--recovery", action="store_true",
                        help="the learned policies' robots recover from stalls (drl_maca.rl.recovery; "
                             "policy_node's recovery parameter; needs --shield): after stall_time s "
                             "without progress, spin towards open space and drive out (default: none, "
                             "the paper)")
    parser.add_argument("--recovery-set", action="append", default=[], metavar="KEY=VALUE",
                        help="a RecoveryConfig setting (stall_time, stall_distance, min_goal, spin_rate, "
                             "open_range, cone, drive_speed, drive_time, stop_range), e.g. "
                             "--recovery-set stall_time=3; implies --recovery")


def _settings_from_args(cls, flag: str, on: bool, items):
    """``cls(**settings)`` of ``--FLAG-set KEY=VALUE`` ``items`` (numbers), or None where neither
    ``on`` nor any item; ValueError naming the bad option."""
    from dataclasses import fields

    items = list(items or [])
    if not on and not items:
        return None
    names = {f.name for f in fields(cls)}
    kw = {}
    for item in items:
        key, sep, value = str(item).partition("=")
        key = key.strip()
        if not sep or key not in names:
            raise ValueError(f"--{flag}-set {item!r}: expected KEY=VALUE with KEY one of "
                             f"{', '.join(sorted(names))}")
        try:
            kw[key] = float(value)
        except ValueError:
            raise ValueError(f"--{flag}-set {item!r}: {value!r} is not a number") from None
    try:
        return cls(**kw)
    except ValueError as exc:
        raise ValueError(f"bad --{flag}-set: {exc}") from None


def shield_from_args(args):
    """The :class:`~drl_maca.rl.shield.ShieldConfig` of :func:`add_shield_arguments`' options, or
    None (no ``--shield``); raises ValueError naming the bad option."""
    from drl_maca.rl.shield import ShieldConfig

    return _settings_from_args(ShieldConfig, "shield", getattr(args, "shield", False),
                               getattr(args, "shield_set", None))


def recovery_from_args(args, shield):
    """The :class:`~drl_maca.rl.recovery.RecoveryConfig` of :func:`add_shield_arguments`'
    ``--recovery`` options, or None (no ``--recovery``); ``shield``: :func:`shield_from_args`' answer
    (the recovery needs one). Raises ValueError naming the bad option."""
    from drl_maca.rl.recovery import RecoveryConfig

    got = _settings_from_args(RecoveryConfig, "recovery", getattr(args, "recovery", False),
                              getattr(args, "recovery_set", None))
    if got is not None and shield is None:
        raise ValueError("--recovery needs --shield: the stall recovery drives out through the safety "
                         "shield (policy_node runs both by default)")
    return got


def scan_errors_from_args(args) -> dict:
    """``{"scan_noise": M, "scan_dropout": P, "fill_gaps": N}`` of
    :func:`add_scan_error_arguments`' options;
    raises ValueError (naming the option) for a value the simulator refuses."""
    from drl_maca.sim import SimConfig

    kw = {"scan_noise": float(args.scan_noise), "scan_dropout": float(args.scan_dropout)}
    try:
        SimConfig(**kw)
    except ValueError as exc:
        raise ValueError(f"bad --scan-noise / --scan-dropout: {exc}") from None
    if args.fill_gaps < 0:
        raise ValueError(f"--fill-gaps must be >= 0 beams (0 = off), got {args.fill_gaps}")
    return {**kw, "fill_gaps": int(args.fill_gaps)}


def scanner_from_args(args) -> Optional[SimulatedScanner]:
    """The :class:`SimulatedScanner` of :func:`add_scanner_arguments`' options, or None (the
    model's laser). Raises ValueError for a bad geometry, or a field of view / beam count
    without ``--scanner-offset``."""
    if args.scanner_offset is None:
        if args.scanner_fov != 180.0 or args.scanner_beams != 512:
            raise ValueError("--scanner-fov and --scanner-beams describe the scanner of "
                             "--scanner-offset: give that too")
        return None
    try:
        return SimulatedScanner(offset=args.scanner_offset, fov=math.radians(args.scanner_fov),
                                beams=args.scanner_beams)
    except ValueError as exc:
        raise ValueError(f"bad --scanner-*: {exc}") from None


class LearnedController(Controller):
    """The trained policy; every robot acts on its own observation only (sensor level).

    ``scanner``: a :class:`SimulatedScanner` the robots carry instead of the model's laser (the
    simulator renders it, the controller re-projects its scans); None = the model's laser.
    ``scan_noise`` [m] / ``scan_dropout``: the errors of the robots' scanner
    (``SimConfig.scan_noise`` / ``scan_dropout``; 0 = exact scans). ``fill_gaps``: close gaps of
    up to that many beams without a return in a surface before the policy sees the scan
    (:func:`drl_maca.sim.scan_gaps.fill_scan_gaps`, as ``policy_node``'s ``fill_gaps``; 0 = off).
    ``shield``: a :class:`~drl_maca.rl.shield.ShieldConfig` to pass every action through the
    safety shield (each robot's newest scan and its own footprint, as ``policy_node``'s
    ``shield``), None = the policy alone (the paper). ``recovery``: a
    :class:`~drl_maca.rl.recovery.RecoveryConfig` for the stall recovery between the policy and
    the shield (as ``policy_node``'s ``recovery``; simulated time; only with a shield), None =
    none."""

    def __init__(self, model_dir, deterministic: bool = True, seed: int = 0, threads: Optional[int] = None,
                 scanner: Optional[SimulatedScanner] = None, scan_noise: float = 0.0,
                 scan_dropout: float = 0.0, fill_gaps: int = 0, shield=None, recovery=None):
        from drl_maca.rl.policy import LearnedPolicy

        self.model_dir = str(model_dir)
        self.deterministic = bool(deterministic)
        self.policy = LearnedPolicy(model_dir, deterministic=deterministic, seed=seed, threads=threads)
        self.name = Path(self.model_dir).name or "learned"
        #: scan frames the policy takes (the simulator of an evaluation stacks as many)
        self.frames = int(self.policy.frames)
        #: the model's laser mount ahead of the centre [m] (model.json laser.offset; the
        #: simulator of an evaluation puts it there); None for a model that does not say
        off = self.policy.laser.get("offset")
        self.laser_offset = None if off is None else float(off)
        self.scanner = scanner
        self.scan_noise, self.scan_dropout = float(scan_noise), float(scan_dropout)
        from drl_maca.sim import SimConfig

        SimConfig(scan_noise=self.scan_noise, scan_dropout=self.scan_dropout)  # says what is wrong
        if isinstance(fill_gaps, bool) or not isinstance(fill_gaps, (int, np.integer)) or fill_gaps < 0:
            raise ValueError(f"fill_gaps must be an integer >= 0 beams (0 = off), got {fill_gaps!r}")
        self.fill_gaps = int(fill_gaps)
        from drl_maca.rl.shield import ShieldConfig

        if shield is not None and not isinstance(shield, ShieldConfig):
            raise ValueError(f"shield must be a ShieldConfig or None, got {shield!r}")
        self.shield = shield
        self._footprints = None
        from drl_maca.rl.recovery import RecoveryConfig

        if recovery is not None and not isinstance(recovery, RecoveryConfig):
            raise ValueError(f"recovery must be a RecoveryConfig or None, got {recovery!r}")
        if recovery is not None and shield is None:
            raise ValueError("the stall recovery drives out through the safety shield: give a shield too "
                             "(--shield; without it the drive out collided: validation set A, session 42)")
        self.recovery = recovery
        self._recovery = None
        d, laser = SimConfig(), self.policy.laser
        #: the model's laser: beams, field of view [rad], range [m]
        self._model_laser = (int(laser.get("beams", d.num_beams)), float(laser.get("fov_rad", d.fov)),
                             float(laser.get("range_max", d.range_max)))
        beams, fov, rmax = self._model_laser
        #: what the shield needs of the model's laser: beam angles [rad], mount [m], range [m]
        self._shield_laser = (-0.5 * fov + (fov / (beams - 1)) * np.arange(beams),
                              float(d.laser_offset if off is None else off), rmax)
        self.reprojector = None
        if scanner is not None:
            from drl_maca.sim.scan_reproject import ScannerMount, ScanReprojector

            self.reprojector = ScanReprojector(
                *self._model_laser, float(d.laser_offset if off is None else off),
                ScannerMount(x=float(scanner.offset)))
            self._src = SimConfig(**scanner.sim_kwargs())
        self._prev = None

    @property
    def sim_laser(self) -> dict:
        """SimConfig fields of the laser the simulator of an evaluation renders."""
        if self.scanner is not None:
            kw = self.scanner.sim_kwargs()
        else:
            kw = {} if self.laser_offset is None else {"laser_offset": self.laser_offset}
        if self.scan_noise > 0 or self.scan_dropout > 0:
            kw.update(scan_noise=self.scan_noise, scan_dropout=self.scan_dropout)
        return kw

    def reset(self, sim, seed: int = 0) -> None:
        self._prev = None
        if not self.deterministic:
            self.policy.reseed(seed)
        if self.shield is not None:
            self._footprints = robot_footprints(sim)
            self._dt, self._w_max = float(sim.config.dt), float(sim.config.w_max)
        if self.recovery is not None:
            from drl_maca.rl.recovery import StallRecovery

            cfg = sim.config
            self._recovery = StallRecovery(len(sim.state.pos), self._shield_laser[0], self.recovery,
                                           v_max=float(cfg.v_max), w_max=float(cfg.w_max))
            self._clock = 0.0  # simulated time [s]; a recovery needs the shield, so self._dt is set

    def _to_model(self, frames: np.ndarray) -> np.ndarray:
        """Scanner frames (..., K) -> what the policy sees (..., model beams): re-projected to
        the model's origin (a scanner elsewhere), then with their gaps filled (``fill_gaps``)."""
        if self.reprojector is not None:
            frames = self.reprojector(frames, -0.5 * self._src.fov, self._src.angle_increment)
        if self.fill_gaps:
            from drl_maca.sim.scan_gaps import fill_scan_gaps

            beams, fov, rmax = self._model_laser
            frames = fill_scan_gaps(frames, -0.5 * fov, fov / (beams - 1), rmax, self.fill_gaps)
        return frames

    def _model_scans(self, raw: np.ndarray) -> np.ndarray:
        """(N, frames, K) scans of the scanner -> (N, frames, model beams) by :meth:`_to_model`.
        A robot's older frames are the last step's frames shifted, so only its newest frame is
        converted when they are."""
        n, f, _ = raw.shape
        out = np.empty((n, f, self._model_laser[0]), dtype=np.float32)
        same = np.zeros(n, dtype=bool)
        if self._prev is not None and f > 1 and self._prev[0].shape == raw.shape:
            same = np.all(raw[:, :-1] == self._prev[0][:, 1:], axis=(1, 2))
        if same.any():
            out[same, :-1] = self._prev[1][same, 1:]
            out[same, -1] = self._to_model(raw[same, -1])
        if not same.all():
            out[~same] = self._to_model(raw[~same])
        self._prev = (raw.copy(), out)
        return out

    def act(self, obs, state: GroundTruth) -> np.ndarray:
        convert = self.reprojector is not None or self.fill_gaps
        scans = self._model_scans(obs.scans) if convert else obs.scans
        act = np.asarray(self.policy.act(scans, obs.goal, obs.vel), dtype=np.float64)
        if self._recovery is not None:
            act, _ = self._recovery.step(act, obs.goal, scans[:, -1], self._clock)
            self._clock += self._dt
        if self.shield is not None:
            from drl_maca.rl.shield import shield_actions

            angles, off, rmax = self._shield_laser
            act, _ = shield_actions(scans[:, -1], act, angles, laser_offset=off, range_max=rmax,
                                    footprint=self._footprints, dt=self._dt, w_max=self._w_max,
                                    config=self.shield)
        act[~(state.active & state.controlled)] = 0.0
        return act

    def settings(self) -> dict:
        return {"name": self.name, "model_dir": self.model_dir, "deterministic": self.deterministic,
                "backend": getattr(self.policy, "backend", None), "frames": self.frames,
                "laser_offset": self.laser_offset,
                "scanner": None if self.scanner is None else asdict(self.scanner),
                "scan_noise": self.scan_noise, "scan_dropout": self.scan_dropout,
                "fill_gaps": self.fill_gaps,
                "shield": None if self.shield is None else self.shield.to_dict(),
                "recovery": None if self.recovery is None else self.recovery.to_dict()}


def robot_footprints(sim) -> list:
    """Each robot's :class:`~drl_maca.rl.shield.Footprint` in ``sim``: a disc's radius, a
    polygon's bounding box around the centre (exact for the centred rectangles of the
    scenarios, larger for any other polygon)."""
    from drl_maca.rl.shield import Footprint

    st = sim.state
    out = []
    for i in range(len(st.shape)):
        if int(st.shape[i]) == 0:
            out.append(Footprint(radius=float(st.radius[i])))
        else:
            out.append(Footprint.of_polygon(st.poly_local[i, : int(st.nverts[i])]))
    return out


class NHORCAController(Controller):
    """NH-ORCA (see :mod:`drl_maca.eval.nh_orca`); one pyrvo simulator per group, ground truth
    positions and velocities of every robot of the group (the paper's setting)."""

    name = "nh-orca"

    def __init__(self, params: Optional[NHORCAParams] = None):
        self.params = params or NHORCAParams()
        self._groups = []
        self._states = []
        self._rng = None

    def reset(self, sim, seed: int = 0) -> None:
        cfg = sim.config
        self._rng = np.random.default_rng([int(seed), 0x0CA])
        self._groups, self._states, self._index, self._segments = [], [], [], []
        for g, sc in enumerate(sim.scenarios):
            idx = np.flatnonzero(sim.group == g)
            self._index.append(idx)
            self._groups.append(ORCAGroup(len(idx), scenario_obstacles(sc), self.params, cfg.dt, cfg.v_max))
            eps0 = np.full(len(idx), 0.0 if self.params.holonomic else self.params.max_error)
            self._states.append(NHORCAState(eps=eps0, last_w=np.zeros(len(idx))))
            self._segments.append(self._obstacle_segments(sc))
        self._scenario_ids = [id(sc) for sc in sim.scenarios]

    @staticmethod
    def _obstacle_segments(sc) -> np.ndarray:
        segs = [sc.all_segments()]
        for c in np.asarray(sc.circles).reshape(-1, 3):
            segs.append(polygon_segments(circle_polygon(c[0], c[1], c[2])))
        return np.concatenate(segs, axis=0).reshape(-1, 4)

    def preferred(self, state: GroundTruth):
        """(N, 2) world-frame preferred velocities in place of NH-ORCA's own, or None (its own)."""
        return None

    def act(self, obs, state: GroundTruth) -> np.ndarray:
        if not self._groups or [id(sc) for sc in state.scenarios] != self._scenario_ids:
            raise RuntimeError(f"{type(self).__name__}: call reset(sim) after every sim.reset() (the scenarios changed)")
        n = len(state.pos)
        act = np.zeros((n, 2))
        drive = state.active & state.controlled
        pref = self.preferred(state)
        for g, idx in enumerate(self._index):
            if not np.any(drive[idx]):
                continue
            a, _ = nh_orca_step(
                self._groups[g], self.params, self._states[g], state.pos[idx], state.theta[idx],
                state.vel[idx], state.radius[idx], state.goal[idx], cooperative=drive[idx],
                controlled=drive[idx], obstacle_segments=self._segments[g], v_max=state.v_max,
                w_max=state.w_max, rng=self._rng, pref=None if pref is None else pref[idx])
            act[idx] = a
        return act

    def settings(self) -> dict:
        return {"name": self.name, **self.params.to_dict()}


class SwirlORCAController(NHORCAController):
    """NH-ORCA around the re-planned swirl (``swirl-orca``; privileged; not in the paper;
    session 49): every robot's preferred velocity is the swirl's (:class:`SwirlController` with
    ``replan``: full speed towards its pure-pursuit aim, its goal at the end), and NH-ORCA keeps
    it clear of whoever is not where the swirl would have them. Where every robot swirls,
    nobody's preferred velocity is in anybody's way and it drives the swirl; where some do not
    (a student that does not swirl yet, an agent that crosses), it avoids them. Its defaults
    (chosen on the circles, session 49): NH-ORCA's tracking error at most 0.08 m (0.15 widens
    every robot so much that the circles crawl) and the swirl's margin 0.2 m. As a teacher
    (``drl-maca demos --teacher swirl-orca``) it labels antipodal circles only, as the swirl
    does (:attr:`applies`). NH-ORCA's symmetry-breaking rotation and noise (``pref_rotation``,
    ``pref_noise``) do not apply: the swirl breaks the symmetry."""

    name = "swirl-orca"

    def __init__(self, params: Optional[NHORCAParams] = None, swirl: Optional[SwirlController] = None):
        super().__init__(params or NHORCAParams(max_error=0.08))
        self.swirl = swirl or SwirlController(margin=0.2, replan=True)
        if not isinstance(self.swirl, SwirlController):
            raise ValueError(f"SwirlORCAController swirl must be a SwirlController, got {type(self.swirl).__name__}")
        self.applies = False

    def reset(self, sim, seed: int = 0) -> None:
        super().reset(sim, seed)
        self.swirl.reset(sim, seed)
        self.applies = self.swirl.applies

    def preferred(self, state: GroundTruth) -> np.ndarray:
        p = np.asarray(state.pos, dtype=np.float64)
        d = self.swirl.aim(p) - p
        return d * (float(state.v_max) / np.maximum(np.linalg.norm(d, axis=1), 1e-9))[:, None]

    def settings(self) -> dict:
        return {**super().settings(), "name": self.name, "swirl": self.swirl.settings()}


class ORCAController(NHORCAController):
    """Holonomic ORCA: pyrvo's own new velocity for each robot (radius R + margin), tracked by a
    heading controller ``w = clip(θ / T)``, ``v = |V| max(cos θ, 0)``. Reference only: the
    robots are not holonomic, so ORCA's guarantees do not hold."""

    name = "orca"

    def __init__(self, params: Optional[NHORCAParams] = None):
        import dataclasses

        p = params or NHORCAParams()
        super().__init__(dataclasses.replace(p, holonomic=True))


def make_controller(spec: str, seed: int = 0, deterministic: bool = True, threads: Optional[int] = None,
                    nh_params: Optional[NHORCAParams] = None,
                    scanner: Optional[SimulatedScanner] = None, scan_noise: float = 0.0,
                    scan_dropout: float = 0.0, fill_gaps: int = 0, shield=None, recovery=None) -> Controller:
    """``nh-orca``, ``orca``, ``straight``, a model directory or ``planner:`` / ``yield:`` + a model
    directory (:class:`~drl_maca.eval.planner.LookaheadPlanner` / ``YieldPlanner``, privileged)
    -> a controller (``scanner``, ``scan_noise``, ``scan_dropout``, ``fill_gaps``: the robots'
    scanner, its errors and the gap filter, ``shield`` the safety shield and ``recovery`` the
    stall recovery, for a learned policy only; see :class:`LearnedController`).

    Raises FileNotFoundError (with the reason) for a path that is not a model directory."""
    key = str(spec).strip()
    from .planner import LookaheadPlanner, YieldPlanner, planner_kind, planner_model

    inner = planner_model(key)
    if inner is not None:  # planner:/yield:MODEL_DIR, a privileged planner around the learned policy
        if inner.lower() in BASELINES:
            raise ValueError(f"--policy {spec!r}: the planner drives around a model directory, not {inner}")
        cls = YieldPlanner if planner_kind(key) == "yield" else LookaheadPlanner
        return cls(make_controller(inner, seed=seed, deterministic=deterministic, threads=threads,
                                   scanner=scanner, scan_noise=scan_noise, scan_dropout=scan_dropout,
                                   fill_gaps=fill_gaps, shield=shield, recovery=recovery))
    if key.lower() == "nh-orca":
        return NHORCAController(nh_params)
    if key.lower() == "orca":
        return ORCAController(nh_params)
    if key.lower() == "straight":
        return StraightController()
    if key.lower() == "swirl-orca":
        return SwirlORCAController(nh_params)
    if key.lower() in ("swirl", "swirl-replan"):
        return SwirlController(replan=key.lower() == "swirl-replan")
    from drl_maca.rl.model_io import model_exists

    if not model_exists(key):
        raise FileNotFoundError(
            f"--policy {spec!r}: not one of {', '.join(BASELINES)} and not a model directory "
            "(a model directory holds model.json and the weights file written by the trainer, e.g. models/stage2)")
    return LearnedController(key, deterministic=deterministic, seed=seed, threads=threads, scanner=scanner,
                             scan_noise=scan_noise, scan_dropout=scan_dropout, fill_gaps=fill_gaps,
                             shield=shield, recovery=recovery)
