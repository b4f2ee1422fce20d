"""Re-projecting a laser scan from where a scanner sits to where the policy's laser sits.

A policy is trained with one laser mount (``model.json`` ``laser.offset``: 0.04 m ahead of the
robot centre for the shipped ``models/stage2``, facing forward). A real robot's scanner sits
wherever its builder put it: further forward, off to a side, turned, or with a wider field of
view. Its beams start at another origin, so a robot beside it falls on other beams than the
policy learned (README, "Session 11": 23 beams at 0.08 m ahead, 45 at 0.04 m). This module moves
the scan's origin to the model's.

Method (:func:`reproject_scans`, tested against the loop-by-loop
:func:`drl_maca.sim.reference.reproject_scan_reference`):

1. **Points.** Every reading with a return (finite and below the model's ``range_max``; NaN =
   invalid, ``range_max`` = no return) is a point ``S + R(yaw) r (cos a, sin a)`` in the robot's
   base frame (``S``, ``yaw``: the scanner's mount), then taken relative to the model's laser
   origin ``M = (offset, 0)``.
2. **Surfaces.** Two returns of neighbouring source beams are joined by a segment when they lie
   closer together than ``max(join_gap, join_factor * r * |angle_increment|)`` (``r`` the larger
   of the two ranges): neighbouring returns off one surface are joined, a jump in depth (the
   edge of a robot in front of a wall) is not. Beams of a 360 deg scanner wrap around.
3. **Beams from the new origin.** Model beam ``j`` reads the distance from ``M`` along its
   direction to the nearest segment, and at most the distance of any point whose direction from
   ``M`` falls into the beam's angular cell (``+-`` half its spacing), so that a point without a
   neighbour (a thin post, a lone return) is never lost. Beams that meet nothing read
   ``range_max``.

A surface the scanner could not see (behind its field of view, or in the shadow of something
the model's origin looks past) is not invented: those beams read what lies behind or
``range_max``, as a model beam outside a narrow scanner's view does in :mod:`drl_maca.ros.msgs`.
A scanner that sees the model's whole view (a wider field of view, or a 180 deg scanner behind
the model's origin) reproduces the model's scan on ~99 % of the beams to 2 cm (the tests compare
it with scans the simulator renders at the model's mount). The rest are the far silhouette
edges of objects beside the robot, where the model's origin looks a few beams past the
object into its shadow as the scanner saw it (0.6 m to the side and 4 cm apart: up to
~0.04 / 0.6 rad, about 11 beams of 512), and the band near ``range_max`` (a wall 4.0-4.04 m from
the scanner but nearer to the model's origin reads ``range_max``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from .kernels import _beam_range, _ray_segment
# the defaults of joining neighbouring returns into a surface (JOIN_GAP [m], JOIN_FACTOR beam
# spacings at range), shared with the gap filter of drl_maca.sim.scan_gaps
from .scan_gaps import JOIN_FACTOR, JOIN_GAP

_TWO_PI = 2.0 * math.pi



@dataclass(frozen=True)
class ScannerMount:
    """Where a scanner sits on the robot (base frame: x forward, y left, z up)."""

    x: float = 0.04
    """Position ahead of the robot centre [m]."""
    y: float = 0.0
    """Position to the left of the robot centre [m]."""
    yaw: float = 0.0
    """Direction of the scanner's zero angle relative to the robot heading [rad],
    counter-clockwise (a scanner mounted upside down instead has a negative angle_increment)."""

    def __post_init__(self):
        for name in ("x", "y", "yaw"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"ScannerMount.{name} must be a finite number, got {v!r}")
        if abs(self.x) > 10.0 or abs(self.y) > 10.0:
            raise ValueError(f"ScannerMount ({self.x}, {self.y}) m is more than 10 m from the robot "
                             "centre: give the mount in metres in the robot's base frame")

    def is_at(self, offset: float, tol: float = 1e-9) -> bool:
        """True when this mount is the forward-facing laser ``offset`` m ahead of the centre."""
        return (abs(self.x - offset) <= tol and abs(self.y) <= tol
                and abs(math.atan2(math.sin(self.yaw), math.cos(self.yaw))) <= tol)


@nb.njit(cache=True)
def reproject_scans(ranges, src_a0, src_inc, sx, sy, syaw, m_off, m_a0, m_inc, n_beams, rmax,
                    join_gap, join_factor):
    """Scans ``ranges`` (S, K) float64 of a scanner at ``(sx, sy, syaw)`` -> (S, n_beams) float64
    ranges of a forward-facing laser ``m_off`` ahead of the centre (module doc).

    ``ranges``: cleaned readings (NaN invalid, ``>= rmax`` no return); source beam ``k`` points
    at ``src_a0 + k * src_inc`` in the scanner frame; model beam ``j`` at ``m_a0 + j * m_inc``
    (``m_inc > 0``)."""
    ns, k_n = ranges.shape
    out = np.full((ns, n_beams), rmax)
    qx = np.empty(k_n)
    qy = np.empty(k_n)
    qb = np.empty(k_n)
    ok = np.zeros(k_n, dtype=np.bool_)
    cosb = np.empty(n_beams)
    sinb = np.empty(n_beams)
    for j in range(n_beams):
        cosb[j] = math.cos(m_a0 + j * m_inc)
        sinb[j] = math.sin(m_a0 + j * m_inc)
    ca = np.empty(k_n)
    sa = np.empty(k_n)
    for k in range(k_n):
        ca[k] = math.cos(src_a0 + k * src_inc + syaw)
        sa[k] = math.sin(src_a0 + k * src_inc + syaw)
    full_turn = abs(abs(src_inc) * k_n - _TWO_PI) < 0.5 * abs(src_inc)
    n_pairs = k_n if full_turn else k_n - 1
    ox = sx - m_off
    a_lo = m_a0 - m_inc
    a_hi = m_a0 + n_beams * m_inc
    for s in range(ns):
        row = out[s]
        # 1. points (and each point into its own model cell)
        for k in range(k_n):
            r = ranges[s, k]
            if not (r < rmax):  # NaN (invalid) or no return
                ok[k] = False
                continue
            px = ox + r * ca[k]
            py = sy + r * sa[k]
            qx[k] = px
            qy[k] = py
            ok[k] = True
            qb[k] = math.atan2(py, px)
            j = int(math.floor((qb[k] - m_a0) / m_inc + 0.5))
            if 0 <= j < n_beams:
                d = math.sqrt(px * px + py * py)
                if d < row[j]:
                    row[j] = d
        # 2.-3. segments between neighbouring returns, cast from the model's origin
        for k in range(n_pairs):
            k2 = k + 1 if k + 1 < k_n else 0
            if not (ok[k] and ok[k2]):
                continue
            ex = qx[k2] - qx[k]
            ey = qy[k2] - qy[k]
            lim = max(join_gap, join_factor * max(ranges[s, k], ranges[s, k2]) * abs(src_inc))
            if ex * ex + ey * ey > lim * lim:
                continue
            ba = qb[k]
            db = qb[k2] - ba  # both in [-pi, pi]: one turn at most to wrap
            if db > math.pi:
                db -= _TWO_PI
            elif db < -math.pi:
                db += _TWO_PI
            lo = ba + min(db, 0.0)
            hi = ba + max(db, 0.0)
            for rep in range(3):
                shift = (rep - 1) * _TWO_PI
                if hi + shift < a_lo or lo + shift > a_hi:
                    continue
                j0, j1 = _beam_range(lo + shift, hi + shift, m_a0, m_inc, n_beams)
                for j in range(j0, j1 + 1):
                    t = _ray_segment(cosb[j], sinb[j], qx[k], qy[k], qx[k2], qy[k2])
                    if t < row[j]:
                        row[j] = t
    return out


class ScanReprojector:
    """Moves scans from a :class:`ScannerMount` to a model laser's origin (module doc).

    Args:
        num_beams, fov, range_max, offset: the model's laser (``LaserSpec`` / ``model.json``).
        mount: where the scanner sits.
        join_gap, join_factor: neighbouring returns closer than
            ``max(join_gap, join_factor * r * |angle_increment|)`` [m] are one surface.
    """

    def __init__(self, num_beams: int, fov: float, range_max: float, offset: float, mount: ScannerMount,
                 join_gap: float = JOIN_GAP, join_factor: float = JOIN_FACTOR):
        if not isinstance(mount, ScannerMount):
            raise TypeError(f"mount must be a ScannerMount, got {type(mount).__name__}")
        for name, v in (("join_gap", join_gap), ("join_factor", join_factor)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        if not (isinstance(num_beams, (int, np.integer)) and num_beams >= 2):
            raise ValueError(f"num_beams must be an integer >= 2, got {num_beams!r}")
        if not (0.0 < fov < _TWO_PI) or not (math.isfinite(range_max) and range_max > 0) \
                or not math.isfinite(offset):
            raise ValueError(f"invalid model laser: fov {fov!r} rad, range_max {range_max!r} m, "
                             f"offset {offset!r} m")
        self.num_beams, self.fov = int(num_beams), float(fov)
        self.range_max, self.offset = float(range_max), float(offset)
        self.mount = mount
        self.join_gap, self.join_factor = float(join_gap), float(join_factor)
        self.angle_min = -0.5 * self.fov
        self.angle_increment = self.fov / (self.num_beams - 1)

    def __call__(self, ranges, angle_min: float, angle_increment: float) -> np.ndarray:
        """Cleaned readings (K,) or (S, K) of the scanner (NaN invalid, ``>= range_max`` no
        return), source beam ``k`` at ``angle_min + k * angle_increment`` -> (num_beams,) or
        (S, num_beams) float32 model ranges."""
        r = np.asarray(ranges, dtype=np.float64)
        single = r.ndim == 1
        r2 = np.ascontiguousarray(r.reshape(1, -1) if single else r.reshape(-1, r.shape[-1]))
        m = self.mount
        out = reproject_scans(r2, float(angle_min), float(angle_increment), m.x, m.y, m.yaw,
                              self.offset, self.angle_min, self.angle_increment, self.num_beams,
                              self.range_max, self.join_gap, self.join_factor)
        out = out.astype(np.float32)
        return out[0] if single else out.reshape(r.shape[:-1] + (self.num_beams,))

    def in_view(self, num_beams: int, angle_min: float, angle_increment: float) -> np.ndarray:
        """(num_beams,) bool: source beams whose direction, turned into the robot frame, lies in
        the model's field of view (plus half a model beam) -- the readings that count when a
        scan is judged by its share of invalid readings."""
        a = angle_min + angle_increment * np.arange(int(num_beams), dtype=np.float64) + self.mount.yaw
        a = (a + math.pi) % _TWO_PI - math.pi
        return np.abs(a) <= 0.5 * self.fov + 0.5 * self.angle_increment
