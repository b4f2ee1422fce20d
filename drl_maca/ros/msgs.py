"""Conversions between ROS messages and the numpy arrays of the simulator and the policy.

Nothing here keeps state except the :class:`ScanResampler` cache; message classes are imported
only inside the functions that build messages, so the numeric parts (REP 117 handling,
resampling, goal geometry) are usable and testable without a ROS graph.

Laser scans: REP 117 and resampling
-----------------------------------
The policy was trained on one laser geometry (the model's ``laser``: 512 beams over 180 deg,
ordered right to left, 4 m range). A real or simulated scanner may differ in beam count, field
of view, ordering (negative ``angle_increment``) and range. :func:`scan_to_model` maps any
``sensor_msgs/LaserScan`` onto the model's beams in two steps.

1. **Cleaning (REP 117)**, per source reading ``r``:

   ============================================  =================================
   reading                                        becomes
   ============================================  =================================
   ``+inf`` (no return)                           the model's ``range_max``
   finite ``r > msg.range_max`` (out of range)   the model's ``range_max``
   ``-inf`` (object too close to measure)         ``0`` (an obstacle at the sensor)
   finite ``msg.range_min <= r <= range_max``     ``min(r, model range_max)``
   ``NaN`` (erroneous measurement)                *invalid*
   finite ``r < msg.range_min`` (incl. negative)  *invalid*
   ============================================  =================================

   Invalid readings carry no information and are left out of step 2. A scan in which more than
   ``max_invalid_fraction`` of the readings that fall into the model's field of view are
   invalid is rejected as a whole (the policy node then stops the robot).

2. **Resampling by angular cells, conservative minimum.** Model beam ``j`` at angle ``a_j``
   owns the cell ``[a_j - h, a_j + h]`` with ``h`` half the model's beam spacing; source beam
   ``k`` at angle ``s_k = angle_min + k * angle_increment`` (wrapped into ``(-pi, pi]``) owns
   ``[s_k - h_s, s_k + h_s]`` with ``h_s = |angle_increment| / 2``. Model beam ``j`` reads the
   **minimum of the valid cleaned readings of every source beam whose cell overlaps its own**
   (overlap longer than 0.1 % of the smaller spacing; cells that merely touch do not count).
   A model beam that no valid reading reaches -- outside the scanner's field of view, or only
   invalid readings in its cell -- reads the model's ``range_max`` (free space: the policy
   cannot see there, exactly as in training where nothing is ever hidden).

   The minimum never hides an obstacle: a finer scanner is reduced conservatively, a coarser
   one is spread over the model beams its cells overlap (each model beam takes the nearer of
   the two neighbouring readings when it falls between them). The same geometry as the
   model's (the simulator's own scans) maps each beam onto itself.

   By default the scanner is taken to be mounted like the model's laser (``laser["offset"]``
   ahead of the robot centre, facing forward, level). A scanner mounted elsewhere
   (:class:`~drl_maca.sim.scan_reproject.ScannerMount`, ``policy_node``'s ``scanner_x``,
   ``scanner_y``, ``scanner_yaw``) has its scan moved to the model's origin instead of step 2:
   its returns become points in the robot frame, neighbouring returns are joined into surfaces
   and the model's beams are cast from the model's origin
   (:mod:`drl_maca.sim.scan_reproject`). The invalid share is then counted over the readings
   whose direction lies in the model's field of view. No TF is looked up: the mount is a
   parameter.
"""
from __future__ import annotations

import array
import math
from collections import OrderedDict
from dataclasses import dataclass
from typing import Optional, Tuple

import numpy as np

TWO_PI = 2.0 * math.pi
#: Largest number of beams accepted in one scan (anything longer is treated as malformed).
MAX_SCAN_BEAMS = 100_000
#: Largest coordinate magnitude accepted in poses and goals [m].
MAX_COORD = 1.0e6
#: Fraction of the smaller beam spacing by which two angular cells must overlap to count.
OVERLAP_TOL = 1.0e-3


# ---------------------------------------------------------------------------- laser geometry
@dataclass(frozen=True)
class LaserSpec:
    """The laser geometry a policy expects (its training laser)."""

    num_beams: int = 512
    """Beams per scan."""
    fov: float = math.pi
    """Field of view [rad], centred on the heading."""
    range_max: float = 4.0
    """Range of a beam without a hit [m]; every model beam is clipped to it."""
    offset: float = 0.04
    """Mount position ahead of the robot centre [m] (the simulator's default)."""

    def __post_init__(self):
        if int(self.num_beams) != self.num_beams or self.num_beams < 2:
            raise ValueError(f"LaserSpec.num_beams must be an integer >= 2, got {self.num_beams!r}")
        if not (0.0 < self.fov < TWO_PI):
            raise ValueError(f"LaserSpec.fov must be in (0, 2 pi) rad, got {self.fov!r}")
        if not (math.isfinite(self.range_max) and self.range_max > 0):
            raise ValueError(f"LaserSpec.range_max must be a positive number of metres, got {self.range_max!r}")
        if not math.isfinite(self.offset):
            raise ValueError(f"LaserSpec.offset must be finite, got {self.offset!r}")

    @property
    def angle_min(self) -> float:
        """Angle of the first (rightmost) beam [rad]."""
        return -0.5 * self.fov

    @property
    def angle_increment(self) -> float:
        """Spacing of the beams [rad]."""
        return self.fov / (self.num_beams - 1)

    def angles(self) -> np.ndarray:
        """Beam angles [rad], right (-fov/2) to left (+fov/2)."""
        return self.angle_min + self.angle_increment * np.arange(self.num_beams, dtype=np.float64)

    @classmethod
    def from_model(cls, laser: Optional[dict]) -> "LaserSpec":
        """From a model's ``laser`` description (``beams``, ``fov_rad``, ``range_max``, ``offset``);
        missing keys take the simulator's defaults."""
        laser = dict(laser or {})
        kw = {}
        if laser.get("beams") is not None:
            kw["num_beams"] = int(laser["beams"])
        if laser.get("fov_rad") is not None:
            kw["fov"] = float(laser["fov_rad"])
        if laser.get("range_max") is not None:
            kw["range_max"] = float(laser["range_max"])
        if laser.get("offset") is not None:
            kw["offset"] = float(laser["offset"])
        return cls(**kw)


def wrap_angle(a):
    """Angle(s) wrapped into [-pi, pi)."""
    return (np.asarray(a, dtype=np.float64) + math.pi) % TWO_PI - math.pi


# ---------------------------------------------------------------------------- REP 117
def clean_ranges(ranges, range_min: float, range_max: float, out_max: float) -> np.ndarray:
    """REP 117 cleaning (table in the module doc). Returns float64 readings with invalid ones as
    ``NaN`` and everything else in ``[0, out_max]``."""
    r = np.asarray(ranges, dtype=np.float64)
    out = np.minimum(r, out_max)                       # finite and +inf readings, clipped
    out[r > range_max] = out_max                       # +inf and out-of-range: no return
    out[r == -np.inf] = 0.0                            # too close
    out[np.isnan(r) | (np.isfinite(r) & (r < range_min))] = np.nan   # erroneous / below min
    return out


# ---------------------------------------------------------------------------- resampling
class ScanResampler:
    """Maps scans of any geometry onto a :class:`LaserSpec` (method in the module doc).

    The index map of a geometry ``(beams, angle_min, angle_increment)`` is computed once and
    cached (``cache_size`` geometries, least recently used dropped). With a ``mount`` other
    than the model's own laser, scans are re-projected to the model's origin instead
    (:class:`~drl_maca.sim.scan_reproject.ScanReprojector`).
    """

    def __init__(self, spec: LaserSpec, cache_size: int = 8, mount=None):
        self.spec = spec
        self._angles = spec.angles()
        self._cache: "OrderedDict[tuple, tuple]" = OrderedDict()
        self._cache_size = int(cache_size)
        self.reprojector = None
        if mount is not None and not mount.is_at(spec.offset):
            from drl_maca.sim.scan_reproject import ScanReprojector

            self.reprojector = ScanReprojector(spec.num_beams, spec.fov, spec.range_max, spec.offset, mount)

    def index_map(self, num_beams: int, angle_min: float, angle_increment: float):
        """``(idx, used)``: ``idx`` (model beams, W) source-beam indices per model beam, padded
        with ``num_beams`` (a sentinel slot); ``used`` (num_beams,) bool, the source beams that
        reach at least one model beam."""
        key = (int(num_beams), float(angle_min), float(angle_increment))
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        n = key[0]
        src = wrap_angle(angle_min + angle_increment * np.arange(n, dtype=np.float64))
        order = np.argsort(src, kind="stable")
        s_sorted = src[order]
        h_m = 0.5 * self.spec.angle_increment
        h_s = 0.5 * abs(angle_increment)
        reach = h_m + h_s - OVERLAP_TOL * min(2 * h_m, 2 * h_s)
        lo = np.searchsorted(s_sorted, self._angles - reach, side="right")
        hi = np.searchsorted(s_sorted, self._angles + reach, side="left")
        width = int(max(1, np.max(hi - lo))) if len(lo) else 1
        cols = lo[:, None] + np.arange(width)[None, :]
        inside = cols < hi[:, None]
        idx = np.full(cols.shape, n, dtype=np.int64)
        idx[inside] = order[cols[inside]]
        used = np.zeros(n, dtype=bool)
        used[idx[inside]] = True
        hit = (idx, used)
        self._cache[key] = hit
        if len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return hit

    def _in_view(self, num_beams: int, angle_min: float, angle_increment: float) -> np.ndarray:
        """The reprojector's ``in_view`` of a geometry, cached like :meth:`index_map`."""
        key = ("in_view", int(num_beams), float(angle_min), float(angle_increment))
        hit = self._cache.get(key)
        if hit is None:
            hit = self._cache[key] = self.reprojector.in_view(*key[1:])
            if len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        else:
            self._cache.move_to_end(key)
        return hit

    def resample(self, cleaned: np.ndarray, angle_min: float, angle_increment: float):
        """Cleaned source readings (NaN = invalid) -> ``(model ranges float32, used, invalid_used)``.

        ``used``: source readings inside the model's field of view; ``invalid_used``: how many of
        them are invalid."""
        n = len(cleaned)
        if self.reprojector is not None:
            used = self._in_view(n, angle_min, angle_increment)
            out = self.reprojector(cleaned, angle_min, angle_increment)
            return out, int(np.count_nonzero(used)), int(np.count_nonzero(np.isnan(cleaned) & used))
        idx, used = self.index_map(n, angle_min, angle_increment)
        padded = np.empty(n + 1, dtype=np.float64)
        padded[:n] = cleaned
        padded[n] = np.inf
        vals = padded[idx]
        vals[np.isnan(vals)] = np.inf
        out = np.min(vals, axis=1)
        out[~np.isfinite(out)] = self.spec.range_max
        n_used = int(np.count_nonzero(used))
        n_bad = int(np.count_nonzero(np.isnan(cleaned) & used))
        return out.astype(np.float32), n_used, n_bad


class ScanError(ValueError):
    """A LaserScan the policy cannot use; the message says why."""


def _finite(*xs) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in xs)


def check_scan_geometry(n: int, angle_min: float, angle_max: float, angle_increment: float,
                        range_min: float, range_max: float) -> None:
    """Raise :class:`ScanError` if the LaserScan header fields are unusable."""
    if n == 0:
        raise ScanError("empty scan (no ranges)")
    if n > MAX_SCAN_BEAMS:
        raise ScanError(f"scan has {n} ranges, more than the {MAX_SCAN_BEAMS} accepted")
    if not _finite(angle_min, angle_max, angle_increment):
        raise ScanError(f"non-finite angles (angle_min {angle_min}, angle_max {angle_max}, "
                        f"angle_increment {angle_increment})")
    if angle_increment == 0.0 or abs(angle_increment) < 1e-7:
        raise ScanError(f"angle_increment {angle_increment} is zero")
    if abs(angle_min) > TWO_PI + 1e-6 or abs(angle_max) > TWO_PI + 1e-6:
        raise ScanError(f"angles outside [-2 pi, 2 pi] (angle_min {angle_min}, angle_max {angle_max})")
    if abs(angle_increment) * (n - 1) > TWO_PI + abs(angle_increment) + 1e-6:
        raise ScanError(f"{n} beams of {angle_increment} rad span more than a full turn")
    expected = (angle_max - angle_min) / angle_increment + 1.0
    if not abs(expected - n) <= 1.0 + 1e-3:
        raise ScanError(f"ranges has {n} values but angle_min/angle_max/angle_increment describe "
                        f"{expected:.1f} beams (wrong-length ranges or inconsistent angles)")
    if not _finite(range_min, range_max) or range_min < 0.0 or range_max <= range_min:
        raise ScanError(f"invalid range limits (range_min {range_min}, range_max {range_max}); "
                        "need 0 <= range_min < range_max, finite")


def scan_to_model(msg, resampler: ScanResampler, max_invalid_fraction: float = 0.5) -> np.ndarray:
    """A ``sensor_msgs/LaserScan`` -> (model beams,) float32 ranges for the policy.

    Raises :class:`ScanError` for an unusable scan (see the module doc)."""
    ranges = np.frombuffer(msg.ranges, dtype=np.float32) if isinstance(msg.ranges, array.array) \
        else np.asarray(msg.ranges, dtype=np.float32)
    check_scan_geometry(len(ranges), msg.angle_min, msg.angle_max, msg.angle_increment,
                        msg.range_min, msg.range_max)
    cleaned = clean_ranges(ranges, msg.range_min, msg.range_max, resampler.spec.range_max)
    out, n_used, n_bad = resampler.resample(cleaned, msg.angle_min, msg.angle_increment)
    if n_used == 0:
        raise ScanError("no beam of this scanner falls into the model's field of view "
                        f"({math.degrees(resampler.spec.fov):.0f} deg ahead)")
    if n_bad > max_invalid_fraction * n_used:
        raise ScanError(f"{n_bad} of the {n_used} readings in the field of view are invalid "
                        f"(NaN or below range_min), more than {max_invalid_fraction:.0%}")
    return out


def ranges_array(values: np.ndarray) -> array.array:
    """float32 ``array.array`` for ``LaserScan.ranges`` (~50x faster than a numpy assignment)."""
    return array.array("f", np.ascontiguousarray(values, dtype=np.float32).tobytes())


# ---------------------------------------------------------------------------- time
def stamp_to_sec(stamp) -> float:
    """``builtin_interfaces/Time`` -> seconds."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def sec_to_stamp(t: float, stamp=None):
    """Seconds -> ``builtin_interfaces/Time`` (filled in place when ``stamp`` is given)."""
    if stamp is None:
        from builtin_interfaces.msg import Time

        stamp = Time()
    ns = int(round(t * 1e9))
    stamp.sec = ns // 1_000_000_000
    stamp.nanosec = ns % 1_000_000_000
    return stamp


# ---------------------------------------------------------------------------- poses
def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> Optional[float]:
    """Heading [rad] of a quaternion (normalised first); None if it is not finite or ~zero."""
    if not _finite(x, y, z, w):
        return None
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if norm < 1e-6:
        return None
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_from_yaw(yaw: float, q=None):
    """Heading -> ``geometry_msgs/Quaternion`` about z (filled in place when ``q`` is given)."""
    if q is None:
        from geometry_msgs.msg import Quaternion

        q = Quaternion()
    q.x = 0.0
    q.y = 0.0
    q.z = math.sin(0.5 * yaw)
    q.w = math.cos(0.5 * yaw)
    return q


@dataclass
class Odom:
    """What the policy needs from a ``nav_msgs/Odometry``."""

    frame_id: str
    """Frame of the pose (the odometry frame)."""
    child_frame_id: str
    """Frame of the twist (the robot base frame)."""
    x: float
    """Position [m] in ``frame_id``."""
    y: float
    """Position [m] in ``frame_id``."""
    yaw: float
    """Heading [rad] in ``frame_id``."""
    v: float
    """Forward velocity [m/s] (twist.linear.x in the base frame)."""
    w: float
    """Yaw rate [rad/s] (twist.angular.z)."""
    stamp: float
    """Header stamp [s] (0 when unset)."""


def odom_from_msg(msg) -> Odom:
    """``nav_msgs/Odometry`` -> :class:`Odom`; raises ValueError for unusable values."""
    p = msg.pose.pose.position
    q = msg.pose.pose.orientation
    t = msg.twist.twist
    if not _finite(p.x, p.y) or abs(p.x) > MAX_COORD or abs(p.y) > MAX_COORD:
        raise ValueError(f"odometry position ({p.x}, {p.y}) is not finite or absurdly large")
    yaw = yaw_from_quaternion(q.x, q.y, q.z, q.w)
    if yaw is None:
        raise ValueError(f"odometry orientation ({q.x}, {q.y}, {q.z}, {q.w}) is not a valid quaternion")
    if not _finite(t.linear.x, t.angular.z):
        raise ValueError(f"odometry twist ({t.linear.x}, {t.angular.z}) is not finite")
    return Odom(msg.header.frame_id, msg.child_frame_id, float(p.x), float(p.y), yaw,
                float(t.linear.x), float(t.angular.z), stamp_to_sec(msg.header.stamp))


def goal_from_msg(msg) -> Tuple[str, float, float, float]:
    """``geometry_msgs/PoseStamped`` -> ``(frame_id, x, y, stamp)``; raises ValueError for
    unusable values. The orientation is ignored (the paper's goal is a position)."""
    p = msg.pose.position
    if not _finite(p.x, p.y) or abs(p.x) > MAX_COORD or abs(p.y) > MAX_COORD:
        raise ValueError(f"goal position ({p.x}, {p.y}) is not finite or absurdly large")
    return msg.header.frame_id, float(p.x), float(p.y), stamp_to_sec(msg.header.stamp)


def base_to_odom(bx: float, by: float, odom: Odom) -> Tuple[float, float]:
    """A point in the robot base frame -> the odometry frame, using the odometry pose."""
    c, s = math.cos(odom.yaw), math.sin(odom.yaw)
    return odom.x + c * bx - s * by, odom.y + s * bx + c * by


def goal_polar(gx: float, gy: float, x: float, y: float, yaw: float) -> Tuple[float, float]:
    """Goal in the robot's polar frame: (distance [m], angle [rad] in [-pi, pi), left positive),
    as the simulator computes it."""
    dx, dy = gx - x, gy - y
    return math.hypot(dx, dy), float(wrap_angle(math.atan2(dy, dx) - yaw))


# ---------------------------------------------------------------------------- observation
def push_scan(stack: np.ndarray, ranges: np.ndarray, fresh: bool) -> None:
    """The paper's scan stack (frames, beams), oldest first, updated in place as the simulator
    does: ``fresh`` (a new episode / goal) fills every frame with ``ranges``, otherwise the
    frames shift by one and ``ranges`` becomes the newest."""
    if fresh:
        stack[:] = ranges
    else:
        stack[:-1] = stack[1:]
        stack[-1] = ranges


def goal_vel_obs(gx: float, gy: float, odom: "Odom", v_max: float, w_max: float):
    """The goal and velocity parts of the observation from odometry: ``(goal, vel)``, each
    (2,) float32 -- goal (distance [m], angle [rad]) as :func:`goal_polar`, velocity the
    odometry twist (v [m/s], w [rad/s]) clipped to ``[0, v_max] x [-w_max, w_max]``."""
    dist, ang = goal_polar(gx, gy, odom.x, odom.y, odom.yaw)
    goal = np.array([dist, ang], dtype=np.float32)
    vel = np.array([min(max(odom.v, 0.0), v_max), min(max(odom.w, -w_max), w_max)],
                   dtype=np.float32)
    return goal, vel


# ---------------------------------------------------------------------------- builders
def twist(v: float = 0.0, w: float = 0.0, msg=None):
    """``geometry_msgs/Twist`` with linear.x = v, angular.z = w (everything else 0)."""
    if msg is None:
        from geometry_msgs.msg import Twist

        msg = Twist()
    msg.linear.x = float(v)
    msg.angular.z = float(w)
    return msg


def twist_to_vw(msg) -> Tuple[float, float]:
    """``geometry_msgs/Twist`` -> (v, w); non-finite values become 0."""
    v, w = float(msg.linear.x), float(msg.angular.z)
    return (v if math.isfinite(v) else 0.0), (w if math.isfinite(w) else 0.0)


def make_scan(spec: LaserSpec, frame_id: str, scan_time: float):
    """A ``sensor_msgs/LaserScan`` template with the geometry of ``spec`` (fill ``ranges`` and
    the stamp)."""
    from sensor_msgs.msg import LaserScan

    msg = LaserScan()
    msg.header.frame_id = frame_id
    msg.angle_min = spec.angle_min
    msg.angle_max = -spec.angle_min
    msg.angle_increment = spec.angle_increment
    msg.time_increment = 0.0
    msg.scan_time = float(scan_time)
    msg.range_min = 0.0
    msg.range_max = float(spec.range_max)
    return msg


def rep117_ranges(values: np.ndarray, range_max: float) -> np.ndarray:
    """Simulated readings (``range_max`` = no hit) -> REP 117 (no hit = ``+inf``), float32."""
    out = np.asarray(values, dtype=np.float32).copy()
    out[out >= np.float32(range_max) * np.float32(1.0 - 1e-6)] = np.inf
    return out


def make_odom(frame_id: str, child_frame_id: str):
    """A ``nav_msgs/Odometry`` template with the given frames."""
    from nav_msgs.msg import Odometry

    msg = Odometry()
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    return msg


def fill_odom(msg, t: float, x: float, y: float, yaw: float, v: float, w: float):
    """Fill an Odometry template in place (stamp, pose, twist); returns it."""
    sec_to_stamp(t, msg.header.stamp)
    msg.pose.pose.position.x = float(x)
    msg.pose.pose.position.y = float(y)
    quaternion_from_yaw(float(yaw), msg.pose.pose.orientation)
    msg.twist.twist.linear.x = float(v)
    msg.twist.twist.angular.z = float(w)
    return msg


def make_goal(frame_id: str, t: float, x: float, y: float, yaw: float = 0.0):
    """``geometry_msgs/PoseStamped`` goal."""
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.frame_id = frame_id
    sec_to_stamp(t, msg.header.stamp)
    msg.pose.position.x = float(x)
    msg.pose.position.y = float(y)
    quaternion_from_yaw(float(yaw), msg.pose.orientation)
    return msg


def make_transform(parent: str, child: str, t: float, x: float, y: float, yaw: float):
    """``geometry_msgs/TransformStamped`` of a planar pose of ``child`` in ``parent``."""
    from geometry_msgs.msg import TransformStamped

    msg = TransformStamped()
    msg.header.frame_id = parent
    msg.child_frame_id = child
    sec_to_stamp(t, msg.header.stamp)
    msg.transform.translation.x = float(x)
    msg.transform.translation.y = float(y)
    quaternion_from_yaw(float(yaw), msg.transform.rotation)
    return msg
