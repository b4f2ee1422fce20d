"""A stall recovery between the policy and the shield: spin towards open space, then drive out.

Not in the paper. A deterministic policy can hold a robot in a *stand-off*: two robots side by
side in a pocket against a block, each with the other on the side its goal lies, creep together
at ~0.01 m/s turning to and fro until they time out (the seventeenth release with the safety
shield on the results page's random layout 3: 8 of 300 robots; the shield never acts on them:
nothing is closing). A recovery behaviour, as a navigation stack's spin / back-up recoveries,
breaks it from the robot's own goal distance and newest scan (sensor level, decentralised):

1. **Stall.** A robot whose goal distance has not fallen by ``stall_distance`` for
   ``stall_time`` seconds while farther than ``min_goal`` from its goal starts a recovery.
2. **Spin** in place towards the half of its scan with more beams reading ``open_range`` or
   more (a tie: the goal's side, then left) at ``spin_rate``, until every beam within ``cone``
   of straight ahead reads ``open_range`` (a disc turns in place without touching anything);
   after a full turn without that it gives up and hands back to the policy.
3. **Drive** straight at ``drive_speed`` for ``drive_time`` seconds, or until a beam within
   ``cone`` reads less than ``stop_range``; then the policy drives again, and the stall clock
   restarts (another ``stall_time`` before the next recovery).

The commands pass through the safety shield after it where the shield is on (``policy_node``'s
default; :class:`~drl_maca.eval.policies.LearnedController`'s ``shield``), so the drive out never
goes into what the scan sees. Time is whatever clock the caller gives (simulated time in an
evaluation, the node clock in ``policy_node``). :class:`StallRecovery` keeps the state of N
robots in arrays (robots on the leading axis); :func:`recovery_reference` is the slow, obvious
one-robot loop it is tested against.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

__all__ = ["RecoveryConfig", "StallRecovery", "recovery_reference", "POLICY", "SPIN", "DRIVE"]

#: modes of a robot: the policy drives, the recovery spins, the recovery drives out
POLICY, SPIN, DRIVE = 0, 1, 2


@dataclass(frozen=True)
class RecoveryConfig:
    """Settings of the stall recovery (validated at construction). The defaults were chosen on
    the validation seeds (``--seed 1000`` / ``2000`` / ``3000``), not on the results page's
    ``--seed 0``."""

    stall_time: float = 5.0
    """Time [s] without ``stall_distance`` of progress towards the goal that starts a recovery."""
    stall_distance: float = 0.1
    """Progress [m] towards the goal that restarts the stall clock."""
    min_goal: float = 0.5
    """No recovery while the goal is nearer than this [m] (waiting there for a robot that stands
    on it is arriving)."""
    spin_rate: float = 1.0
    """Turning rate [rad/s] of the spin (clipped to the robot's w_max by the caller)."""
    open_range: float = 0.8
    """Range [m] that counts as open: the spin picks the half of the scan with more such beams
    and stops where every beam within ``cone`` reads it."""
    cone: float = 0.4
    """Half-width [rad] of the sector ahead that must be open to drive out."""
    drive_speed: float = 0.3
    """Speed [m/s] of the drive out (clipped to the robot's v_max by the caller)."""
    drive_time: float = 2.0
    """Longest drive out [s]."""
    stop_range: float = 0.3
    """The drive out ends where a beam within ``cone`` reads less than this [m]."""

    def __post_init__(self):
        def need(ok, name, text):
            if not ok:
                raise ValueError(f"RecoveryConfig.{name} {getattr(self, name)!r}: {text}")

        for name in ("stall_time", "stall_distance", "min_goal", "spin_rate", "open_range", "cone",
                     "drive_speed", "drive_time", "stop_range"):
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
                 name, "must be a finite number")
        need(self.stall_time > 0, "stall_time", "must be > 0 s")
        need(self.stall_distance > 0, "stall_distance", "must be > 0 m")
        need(self.min_goal >= 0, "min_goal", "must be >= 0 m")
        need(self.spin_rate > 0, "spin_rate", "must be > 0 rad/s")
        need(self.open_range > 0, "open_range", "must be > 0 m")
        need(0 < self.cone <= math.pi / 2, "cone", "must be in (0, pi/2] rad")
        need(self.drive_speed > 0, "drive_speed", "must be > 0 m/s")
        need(self.drive_time > 0, "drive_time", "must be > 0 s")
        need(0 <= self.stop_range < self.open_range, "stop_range", "must be in [0, open_range) m")

    def to_dict(self) -> dict:
        return asdict(self)


class StallRecovery:
    """The recovery of ``n`` robots whose scans have beams at ``angles`` [rad] (left positive).

    :meth:`step` takes the policy's actions and returns the commands; ``v_max`` / ``w_max``
    clip the recovery's own speed and turn. Every array has the robots on its leading axis."""

    def __init__(self, n: int, angles, config: RecoveryConfig = RecoveryConfig(),
                 v_max: float = 1.0, w_max: float = 1.0):
        if not isinstance(config, RecoveryConfig):
            raise ValueError(f"config must be a RecoveryConfig, got {config!r}")
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"StallRecovery needs n >= 1 robots, got {n!r}")
        angles = np.asarray(angles, dtype=np.float64).reshape(-1)
        if angles.size < 2 or not np.all(np.isfinite(angles)):
            raise ValueError("StallRecovery needs the finite angles [rad] of at least two beams")
        if not (v_max > 0 and w_max > 0):
            raise ValueError(f"StallRecovery needs v_max > 0 and w_max > 0, got {v_max}, {w_max}")
        self.config, self.n = config, int(n)
        self.angles = angles
        self._ahead = np.abs(angles) <= config.cone
        if not self._ahead.any():
            raise ValueError(f"RecoveryConfig.cone {config.cone} rad holds no beam of the scan")
        self._left, self._right = angles > 0, angles < 0
        self.speed = min(config.drive_speed, float(v_max))
        self.turn = min(config.spin_rate, float(w_max))
        self.reset()

    def reset(self, rows=None) -> None:
        """Forget the stall clock and any recovery of ``rows`` (all robots by default): a new
        goal, a new episode."""
        if rows is None:
            self.mode = np.zeros(self.n, dtype=np.int8)
            self.best = np.full(self.n, np.inf)
            self.since = np.full(self.n, np.nan)  # time of the last progress [s]
            self.side = np.zeros(self.n)
            self.until = np.zeros(self.n)  # end of the spin's full turn / of the drive out [s]
            self.started = 0
            return
        self.mode[rows] = POLICY
        self.best[rows] = np.inf
        self.since[rows] = np.nan

    def step(self, actions, goal, scan, now: float):
        """``(commands (n, 2), modes (n,))`` for the policy's ``actions`` (n, 2) (v [m/s],
        w [rad/s]), ``goal`` (n, 2) (distance [m], angle [rad]), the newest ``scan`` (n, beams)
        [m] and the time ``now`` [s]; ``modes`` is each robot's :data:`POLICY` / :data:`SPIN` /
        :data:`DRIVE` after this step."""
        cfg = self.config
        act = np.array(actions, dtype=np.float64).reshape(self.n, 2)
        goal = np.asarray(goal, dtype=np.float64).reshape(self.n, 2)
        scan = np.asarray(scan, dtype=np.float64).reshape(self.n, -1)
        now = float(now)
        dist = goal[:, 0]
        front = scan[:, self._ahead].min(axis=1)
        # 1. the stall clock of the robots the policy drives
        pol = self.mode == POLICY
        moved = pol & ((dist <= self.best - cfg.stall_distance) | np.isnan(self.since))
        self.best[moved], self.since[moved] = dist[moved], now
        stall = pol & ~moved & (now - self.since >= cfg.stall_time) & (dist > cfg.min_goal)
        if stall.any():
            rows = np.flatnonzero(stall)
            opened = scan[rows] >= cfg.open_range
            left = (opened & self._left).sum(axis=1)
            right = (opened & self._right).sum(axis=1)
            tie = np.where(goal[rows, 1] < 0, -1.0, 1.0)
            self.side[rows] = np.where(left > right, 1.0, np.where(right > left, -1.0, tie))
            self.mode[rows], self.until[rows] = SPIN, now + 2 * math.pi / self.turn
            self.started += rows.size
        # 2. the spin: towards the open side until the way ahead is open, at most a full turn
        spin = self.mode == SPIN
        out = spin & (front >= cfg.open_range)
        self.mode[out], self.until[out] = DRIVE, now + cfg.drive_time
        spin &= ~out
        give_up = spin & (now >= self.until)
        # 3. the drive out: straight on until the time is up or something is near ahead
        drive = self.mode == DRIVE
        done = drive & ((now >= self.until) | (front < cfg.stop_range))
        back = give_up | done
        self.mode[back] = POLICY
        self.best[back], self.since[back] = dist[back], now
        spin &= ~give_up
        drive &= ~done
        act[spin, 0], act[spin, 1] = 0.0, self.side[spin] * self.turn
        act[drive, 0], act[drive, 1] = self.speed, 0.0
        return act, self.mode.copy()


def recovery_reference(actions, goals, scans, times, angles, config: RecoveryConfig = RecoveryConfig(),
                       v_max: float = 1.0, w_max: float = 1.0):
    """One robot's commands over a sequence of steps (``actions`` (T, 2), ``goals`` (T, 2),
    ``scans`` (T, beams), ``times`` (T,)), written as the plain loop of the module docstring:
    the slow, obvious version :class:`StallRecovery` is tested against. Returns ``(commands
    (T, 2), modes (T,))``."""
    cfg = config
    angles = [float(a) for a in angles]
    speed, turn = min(cfg.drive_speed, v_max), min(cfg.spin_rate, w_max)
    mode, best, since, side, until = POLICY, math.inf, None, 0.0, 0.0
    cmds, modes = [], []
    for act, goal, scan, now in zip(actions, goals, scans, times):
        v, w = float(act[0]), float(act[1])
        dist, bearing, now = float(goal[0]), float(goal[1]), float(now)
        front = min(r for r, a in zip(scan, angles) if abs(a) <= cfg.cone)
        if mode == POLICY:
            if since is None or dist <= best - cfg.stall_distance:
                best, since = dist, now
            elif now - since >= cfg.stall_time and dist > cfg.min_goal:
                left = sum(1 for r, a in zip(scan, angles) if a > 0 and r >= cfg.open_range)
                right = sum(1 for r, a in zip(scan, angles) if a < 0 and r >= cfg.open_range)
                if left != right:
                    side = 1.0 if left > right else -1.0
                else:
                    side = -1.0 if bearing < 0 else 1.0
                mode, until = SPIN, now + 2 * math.pi / turn
        if mode == SPIN:
            if front >= cfg.open_range:
                mode, until = DRIVE, now + cfg.drive_time
            elif now >= until:
                mode, best, since = POLICY, dist, now
            else:
                v, w = 0.0, side * turn
        if mode == DRIVE:
            if now >= until or front < cfg.stop_range:
                mode, best, since = POLICY, dist, now
            else:
                v, w = speed, 0.0
        cmds.append((v, w))
        modes.append(mode)
    return np.array(cmds, dtype=np.float64).reshape(-1, 2), np.array(modes, dtype=np.int8)
