"""A safety shield between the policy and the wheels: never drive into what the scan sees.

Not in the paper (its policy drives alone). The learned policy's collisions are nearly all with
something it sees at the moment of the step (the shield below removes every one of them on the
circles, see "Results" in the README), so a rule on the newest scan frame can hold them off:

1. **Speed cap.** Every return of the newest scan is a point ``p`` in the robot frame (x ahead,
   y left, from the robot centre: the laser sits ``laser_offset`` ahead of it). Its *gap* is its
   distance to the robot's footprint (a box of half sizes ``half_x``, ``half_y`` grown by
   ``radius``: a disc when the half sizes are 0), measured for the heading half a step on
   (``w dt / 2``), and driving forward at ``v`` closes that gap at ``c v`` with the *closing
   factor* ``c`` in [-1, 1] (``x / |p|`` for a disc). Each point with ``c > min_closing`` allows
   ``v <= (gap - min_gap) / (horizon c)``: the robot keeps ``min_gap`` to it for ``horizon``
   seconds if the point stands still. ``v`` becomes ``min(v, cap)``, ``cap >= 0``.
2. **Turn away when blocked.** Where the cap is below ``block_ratio`` times the policy's ``v``,
   the robot turns away from the point that set the cap (the side opposite its bearing; a point
   straight ahead: to the right) at ``max(|w|, turn_rate)``: a policy that was never trained this
   close to anything would otherwise stand facing it until it times out (the group swap: 24
   of 120 robots without this rule).
3. **No sweeping turns near a wall** (footprints that are not discs): a box turning in place sweeps
   a disc of its corner radius, so ``w`` is 0 while a return lies within that radius plus
   ``min_gap`` of the centre. A disc turns in place without touching anything.

It uses the robot's own scan and footprint only (sensor level, decentralised, like the policy).
It cannot help against what the scan does not see (behind or beside the robot beyond the 180°
field of view) or a robot that drives into a stopped one (the non-cooperative agents).

:func:`shield_actions` is vectorised over robots and beams; :func:`shield_reference` is the slow,
obvious loop it is tested against. :func:`imitation_targets` turns the shield's correction of a
policy's action means into training labels (``PPOConfig.shield_imitation``: the policy learns
where the shield would have acted, without the shield in the loop).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Optional, Tuple

import numpy as np

__all__ = ["ShieldConfig", "Footprint", "shield_actions", "shield_reference", "imitation_targets"]


@dataclass(frozen=True)
class ShieldConfig:
    """Settings of the safety shield (validated at construction). The defaults were chosen on
    the validation seeds (``--seed 1000``) with the seventh release, never on the results
    page's ``--seed 0``."""

    horizon: float = 0.3
    """Time [s] for which the robot must keep ``min_gap`` to every point it drives towards:
    ``v <= (gap - min_gap) / (horizon * closing)``. Longer = slower near things."""
    min_gap: float = 0.02
    """Smallest gap [m] between the footprint and a scan point that the cap allows (0 lets
    corners between beams and the step's discretisation through)."""
    block_ratio: float = 0.5
    """The robot counts as blocked where the cap is below this fraction of the policy's v; then
    it turns away (0 = never turn)."""
    turn_rate: float = 0.5
    """Smallest turning rate [rad/s] away from the blocking point while blocked (clipped to the
    robot's w_max)."""
    min_closing: float = 0.05
    """Points whose closing factor (the gap's rate of change per m/s of v, 1 = dead ahead) is at
    most this are not limiting (beside or behind the robot)."""

    def __post_init__(self):
        def need(ok, name, text):
            if not ok:
                raise ValueError(f"ShieldConfig.{name} {getattr(self, name)!r}: {text}")

        for name in ("horizon", "min_gap", "block_ratio", "turn_rate", "min_closing"):
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
                 name, "must be a finite number")
        need(self.horizon > 0, "horizon", "must be > 0 s")
        need(self.min_gap >= 0, "min_gap", "must be >= 0 m")
        need(0 <= self.block_ratio <= 1, "block_ratio", "must be in [0, 1]")
        need(self.turn_rate >= 0, "turn_rate", "must be >= 0 rad/s")
        need(0 <= self.min_closing < 1, "min_closing", "must be in [0, 1)")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Footprint:
    """A robot's body around its centre: a box of half sizes ``half_x`` (ahead) and ``half_y``
    (left) grown by ``radius`` [m]; ``Footprint(radius=0.12)`` is the paper's disc,
    ``Footprint(half_x=0.2, half_y=0.125)`` a 0.4 x 0.25 m rectangle."""

    radius: float = 0.12
    half_x: float = 0.0
    half_y: float = 0.0

    def __post_init__(self):
        for name in ("radius", "half_x", "half_y"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"Footprint.{name} must be a finite number >= 0 m, got {v!r}")
        if self.radius + self.half_x + self.half_y <= 0:
            raise ValueError("Footprint: radius, half_x and half_y are all 0 (no body); give the "
                             "robot's radius, or its half length and half width")

    @classmethod
    def of_polygon(cls, vertices) -> "Footprint":
        """The box around the centre that bounds a body-frame polygon (V, 2) [m]: exact for a
        rectangle centred on the robot, larger for any other polygon."""
        v = np.abs(np.asarray(vertices, dtype=np.float64).reshape(-1, 2))
        return cls(radius=0.0, half_x=float(v[:, 0].max()), half_y=float(v[:, 1].max()))

    @property
    def is_disc(self) -> bool:
        return self.half_x == 0 and self.half_y == 0

    @property
    def outer_radius(self) -> float:
        """Largest distance of the body from the centre [m] (what a turn in place sweeps)."""
        return math.hypot(self.half_x, self.half_y) + self.radius


def _as_footprints(footprint, n: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One Footprint, a sequence of n, or an (n,) array of disc radii [m] -> (radius, half_x,
    half_y) arrays of shape (n,)."""
    if isinstance(footprint, np.ndarray) and footprint.dtype.kind == "f":
        rad = np.asarray(footprint, dtype=np.float64)
        if rad.shape != (n,) or not np.all(np.isfinite(rad) & (rad > 0)):
            raise ValueError(f"footprint: an array of disc radii must hold {n} finite values "
                             f"> 0 [m], got shape {rad.shape}")
        return rad, np.zeros(n), np.zeros(n)
    fps = [footprint] * n if isinstance(footprint, Footprint) else list(footprint)
    if len(fps) != n or not all(isinstance(f, Footprint) for f in fps):
        raise ValueError(f"footprint: give one Footprint or one per robot ({n}), got {footprint!r}")
    return (np.array([f.radius for f in fps], dtype=np.float64),
            np.array([f.half_x for f in fps], dtype=np.float64),
            np.array([f.half_y for f in fps], dtype=np.float64))


def _check(ranges, actions, beam_angles) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    r = np.asarray(ranges, dtype=np.float64)
    a = np.asarray(actions, dtype=np.float64)
    ang = np.asarray(beam_angles, dtype=np.float64)
    if r.ndim != 2 or ang.shape != (r.shape[1],):
        raise ValueError(f"ranges must be (robots, beams) with beams = len(beam_angles) "
                         f"({ang.shape}), got {r.shape}")
    if a.shape != (r.shape[0], 2):
        raise ValueError(f"actions must be (robots, 2) = (v, w) for the {r.shape[0]} scans, got {a.shape}")
    return r, a, ang


def shield_actions(ranges, actions, beam_angles, *, laser_offset: float, range_max: float,
                   footprint, dt: float, w_max: float, config: Optional[ShieldConfig] = None,
                   ) -> Tuple[np.ndarray, dict]:
    """The shielded ``(N, 2)`` actions (v [m/s], w [rad/s]) and ``info`` (``cap`` (N,) the speed
    cap [m/s], ``slowed`` / ``turned`` / ``held`` (N,) bool: v lowered, w turned away, w held at
    0 by rule 3).

    ``ranges`` (N, K) [m]: each robot's newest scan from its laser ``laser_offset`` m ahead of its
    centre, beams at ``beam_angles`` (K,) [rad] from the heading; a range ``>= range_max`` or not
    finite is no return. ``footprint``: one :class:`Footprint` or one per robot. ``dt`` [s]: the
    control period; ``w_max`` [rad/s]: the turning bound. A robot with v <= 0 is left as it is
    (nothing to cap). ``footprint`` may also be an (N,) float array of disc radii [m] (the
    trainer's robots, without a Python object per robot)."""
    cfg = config or ShieldConfig()
    r, act, ang = _check(ranges, actions, beam_angles)
    n = r.shape[0]
    rad, hx, hy = _as_footprints(footprint, n)
    out = act.copy()
    v, w = act[:, 0], act[:, 1]
    hit = np.isfinite(r) & (r < range_max)
    rr = np.where(hit, r, range_max)
    # points in the robot frame (x ahead, y left), then as seen from the heading half a step on
    px = laser_offset + rr * np.cos(ang)[None, :]
    py = rr * np.sin(ang)[None, :]
    d = -0.5 * w * dt
    cd, sd = np.cos(d)[:, None], np.sin(d)[:, None]
    x, y = cd * px - sd * py, sd * px + cd * py
    ex = np.maximum(np.abs(x) - hx[:, None], 0.0)
    ey = np.maximum(np.abs(y) - hy[:, None], 0.0)
    e = np.hypot(ex, ey)
    gap = e - rad[:, None]
    inside = e <= 1e-12  # a point inside the box itself: closing as if dead ahead or behind
    closing = np.where(inside, np.sign(x), np.sign(x) * ex / np.where(inside, 1.0, e))
    limiting = hit & (closing > cfg.min_closing)
    lim = np.where(limiting, (gap - cfg.min_gap) / (cfg.horizon * np.where(limiting, closing, 1.0)), np.inf)
    j = np.argmin(lim, axis=1)
    rows = np.arange(n)
    cap = np.maximum(lim[rows, j], 0.0)
    moving = v > 0
    slowed = moving & (cap < v)
    out[slowed, 0] = cap[slowed]
    turned = moving & (cap < cfg.block_ratio * v) if cfg.block_ratio > 0 and cfg.turn_rate > 0 \
        else np.zeros(n, dtype=bool)
    if turned.any():
        away = -np.sign(ang[j])
        away[away == 0] = -1.0
        rate = np.minimum(np.maximum(np.abs(w), cfg.turn_rate), w_max)
        out[turned, 1] = (away * rate)[turned]
    outer = np.hypot(hx, hy) + rad
    near = hit & (np.hypot(px, py) < (outer + cfg.min_gap)[:, None])
    held = (hx + hy > 0) & near.any(axis=1) & (out[:, 1] != 0)
    out[held, 1] = 0.0
    return out, {"cap": cap, "slowed": slowed, "turned": turned, "held": held}


def imitation_targets(means, ranges, beam_angles, *, laser_offset: float, range_max: float,
                      footprint, dt: float, v_max: float, w_max: float,
                      config: Optional[ShieldConfig] = None) -> Tuple[np.ndarray, np.ndarray]:
    """The shield's correction of a policy's action means, as imitation labels for training
    (``PPOConfig.shield_imitation``): ``(targets (N, 2), mask (N,) bool)``.

    ``means`` (N, 2): the policy's action means as the network gives them (v may exceed
    ``v_max`` where ``v_gain`` > 1). The shield acts on them as they would be executed (clipped
    to [0, v_max] x [-w_max, w_max]); ``mask`` marks the robots whose v it lowers or whose w it
    changes. ``targets`` holds the shield's v where it lowered v and the shield's w where it
    changed w, and the mean itself in every other component, so a squared error towards the
    target pulls only what the shield corrected. Other arguments: :func:`shield_actions`."""
    m = np.asarray(means, dtype=np.float64)
    if m.ndim != 2 or m.shape[1] != 2:
        raise ValueError(f"means must be (robots, 2) = (v, w), got {m.shape}")
    executed = np.clip(m, [0.0, -w_max], [v_max, w_max])
    out, _ = shield_actions(ranges, executed, beam_angles, laser_offset=laser_offset,
                            range_max=range_max, footprint=footprint, dt=dt, w_max=w_max,
                            config=config)
    slowed = out[:, 0] < executed[:, 0] - 1e-9
    turned = np.abs(out[:, 1] - executed[:, 1]) > 1e-9
    targets = np.stack([np.where(slowed, out[:, 0], m[:, 0]),
                        np.where(turned, out[:, 1], m[:, 1])], axis=1)
    return targets, slowed | turned


def shield_reference(ranges, actions, beam_angles, *, laser_offset, range_max, footprint, dt, w_max,
                     config=None) -> np.ndarray:
    """:func:`shield_actions` as a plain loop over robots and beams (the test reference)."""
    cfg = config or ShieldConfig()
    r, act, ang = _check(ranges, actions, beam_angles)
    fps = [footprint] * r.shape[0] if isinstance(footprint, Footprint) else list(footprint)
    out = act.copy()
    for i in range(r.shape[0]):
        v, w = float(act[i, 0]), float(act[i, 1])
        fp = fps[i]
        best, best_angle, near = math.inf, 0.0, False
        for k in range(r.shape[1]):
            rk = float(r[i, k])
            if not (math.isfinite(rk) and rk < range_max):
                continue
            px, py = laser_offset + rk * math.cos(ang[k]), rk * math.sin(ang[k])
            if math.hypot(px, py) < fp.outer_radius + cfg.min_gap:
                near = True
            d = -0.5 * w * dt  # the point seen from the heading half a step on
            x = math.cos(d) * px - math.sin(d) * py
            y = math.sin(d) * px + math.cos(d) * py
            ex, ey = max(abs(x) - fp.half_x, 0.0), max(abs(y) - fp.half_y, 0.0)
            e = math.hypot(ex, ey)
            closing = math.copysign(1.0, x) * (1.0 if e == 0 else ex / e)
            if x == 0:
                closing = 0.0
            if closing <= cfg.min_closing:
                continue
            limit = (e - fp.radius - cfg.min_gap) / (cfg.horizon * closing)
            if limit < best:
                best, best_angle = limit, float(ang[k])
        if v > 0:
            cap = max(best, 0.0)
            if cap < v:
                out[i, 0] = cap
                if cfg.block_ratio > 0 and cfg.turn_rate > 0 and cap < cfg.block_ratio * v:
                    away = -1.0 if best_angle >= 0 else 1.0
                    out[i, 1] = away * min(max(abs(w), cfg.turn_rate), w_max)
        if not fp.is_disc and near:
            out[i, 1] = 0.0
    return out
