"""Simulator configuration: robot, laser and reward constants of the paper (Sections III, IV-A)."""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class SimConfig:
    """Constants of the simulated robots, their laser and the reward (paper Sec. IV-A).

    Validated at construction; every field has a unit.
    """

    dt: float = 0.1
    """Control period [s]: one policy action per laser scan (paper: 10 Hz control)."""
    v_max: float = 1.0
    """Largest translational velocity [m/s]; v is clipped to [0, v_max] (paper: v in (0, 1))."""
    w_max: float = 1.0
    """Largest rotational velocity magnitude [rad/s]; w is clipped to [-w_max, w_max] (paper)."""
    num_beams: int = 512
    """Laser beams per scan (paper: 512)."""
    fov: float = math.pi
    """Laser field of view [rad], centred on the heading (paper: 180 degrees)."""
    range_max: float = 4.0
    """Laser maximum range [m]; beams without a hit read this value (paper: 4 m)."""
    laser_offset: float = 0.04
    """Laser mount position ahead of the robot centre along its heading [m] (the paper: 'mounted
    on the forepart of the robot instead of the center'). 0.04 m, a third of the default 0.12 m
    radius, is where the shipped models/stage2 (fifth and sixth releases) drives; models/stage1 and the
    first four releases of models/stage2 were trained with 0.08 m (two thirds), where a
    neighbour 0.3 m to the side, shoulder to shoulder, falls on 23 of the 512 beams (45 at
    0.04 m, 67 at the centre; README, "Session 11"). A model records its mount
    (``laser.offset``) and the evaluation simulates its laser there."""
    scan_noise: float = 0.0
    """Std [m] of zero-mean Gaussian noise added to every return of a scan (a beam that hit
    something; a beam without a hit still reads ``range_max``), the result clipped to
    [0, range_max]. 0 = exact ranges (the paper). Not in the paper: a real scanner's range noise
    (of the order of 1-3 cm), for training with it and for measuring a model under it."""
    scan_dropout: float = 0.0
    """Probability [0, 1) that a beam of a scan reports no return (reads ``range_max``), each beam
    of each scan drawn independently, after ``scan_noise``. 0 = every return is reported (the
    paper). Not in the paper: a real scanner misses returns on dark, glossy or grazing
    surfaces."""
    frames: int = 3
    """Consecutive scans stacked in an observation (paper: 3)."""
    arrival_radius: float = 0.1
    """A robot has arrived when ||p - g|| < arrival_radius [m] (paper eq. for (g)r)."""
    r_arrival: float = 15.0
    """Reward on arrival (paper: r_arrival = 15)."""
    w_g: float = 2.5
    """Weight of the progress reward per metre of approach (paper: omega_g = 2.5)."""
    r_collision: float = -15.0
    """Reward on a collision with a robot or an obstacle (paper: r_collision = -15)."""
    w_w: float = -0.1
    """Weight of the rotation penalty per rad/s (paper: omega_w = -0.1)."""
    w_threshold: float = 0.7
    """The rotation penalty applies when |w| > w_threshold [rad/s] (paper: 0.7)."""
    w_proximity: float = 0.0
    """Weight of the proximity penalty per metre of clearance below ``proximity_margin``, per
    step (<= 0; 0 = off, the paper's reward). The clearance is what the robot's own newest scan
    sees: the smallest beam range minus the beam's path from the laser to the robot's own disc
    edge. Not in the paper: a dense signal before the sparse collision penalty."""
    proximity_margin: float = 0.2
    """Clearance [m] below which the proximity penalty applies (used when w_proximity < 0)."""
    w_keep_right: float = 0.0
    """Weight of the keep-right penalty per step (<= 0; 0 = off, the paper's reward): ``w *
    (v / v_max) * min(max(a, 0), pi / 2)`` with ``a`` the angle [rad] from the bearing of the
    goal to the robot's heading (positive to the left) after the step and ``v`` its commanded
    speed. Driving to the left of the goal's bearing costs, driving to its right does not, so
    robots that meet agree on the side on which to pass. Not in the paper (a social norm as in
    Chen et al. 2017, "Socially aware motion planning with deep reinforcement learning")."""
    progress: str = "euclidean"
    """Distance the progress reward measures: ``"euclidean"``, the straight line to the goal
    (the paper), or ``"geodesic"``, the shortest collision-free path of the robot's centre
    around the scenario's walls and obstacles (:mod:`drl_maca.sim.geodesic`; equal to the
    straight line wherever the goal is in sight). Other robots are not obstacles to it. The
    observation and the arrival test keep the straight line. Not in the paper."""
    geodesic_resolution: float = 0.1
    """Cell size [m] of the geodesic distance fields (``progress="geodesic"``)."""

    def __post_init__(self):
        def need(cond, field, msg):
            if not cond:
                raise ValueError(f"SimConfig.{field}: {msg} (got {getattr(self, field)!r})")

        need(self.dt > 0 and math.isfinite(self.dt), "dt", "must be a positive number of seconds")
        need(self.v_max > 0, "v_max", "must be > 0 m/s")
        need(self.w_max > 0, "w_max", "must be > 0 rad/s")
        need(isinstance(self.num_beams, int) and self.num_beams >= 2, "num_beams", "must be an integer >= 2")
        need(0 < self.fov < 2 * math.pi, "fov", "must be in (0, 2*pi) rad")
        need(self.range_max > 0, "range_max", "must be > 0 m")
        need(math.isfinite(self.laser_offset) and self.laser_offset >= 0, "laser_offset",
             "must be a finite distance >= 0 m ahead of the robot centre (0 = at the centre)")
        need(math.isfinite(self.scan_noise) and 0 <= self.scan_noise < self.range_max, "scan_noise",
             "must be a std in [0, range_max) m (0 = exact ranges)")
        need(math.isfinite(self.scan_dropout) and 0 <= self.scan_dropout < 1, "scan_dropout",
             "must be a probability in [0, 1) (0 = every return reported)")
        need(isinstance(self.frames, int) and self.frames >= 1, "frames", "must be an integer >= 1")
        need(self.arrival_radius > 0, "arrival_radius", "must be > 0 m")
        need(math.isfinite(self.r_collision) and self.r_collision < 0, "r_collision",
             "must be a finite reward < 0 (the paper: -15)")
        need(self.w_threshold >= 0, "w_threshold", "must be >= 0 rad/s")
        need(self.w_proximity <= 0 and math.isfinite(self.w_proximity), "w_proximity",
             "must be a finite number <= 0 per metre (0 = off)")
        need(0 <= self.proximity_margin < self.range_max, "proximity_margin", "must be in [0, range_max) m")
        need(math.isfinite(self.w_keep_right) and self.w_keep_right <= 0, "w_keep_right",
             "must be a finite number <= 0 per rad (0 = off)")
        need(self.progress in ("euclidean", "geodesic"), "progress",
             "must be 'euclidean' (the paper) or 'geodesic' (around the obstacles)")
        need(isinstance(self.geodesic_resolution, (int, float)) and math.isfinite(self.geodesic_resolution)
             and 0.01 <= self.geodesic_resolution <= 1.0, "geodesic_resolution", "must be in [0.01, 1] m")

    @property
    def angle_increment(self) -> float:
        """Angle between neighbouring beams [rad] (ROS LaserScan.angle_increment)."""
        return self.fov / (self.num_beams - 1)

    def beam_angles(self):
        """Beam angles [rad] relative to the heading, from -fov/2 (right) to +fov/2 (left)."""
        import numpy as np

        return -0.5 * self.fov + self.angle_increment * np.arange(self.num_beams, dtype=np.float64)

    def to_dict(self) -> dict:
        return asdict(self)
