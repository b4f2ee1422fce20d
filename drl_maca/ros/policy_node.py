"""``policy_node``: one robot's learned collision-avoidance controller (scan + odom + goal -> cmd_vel).

Run it in the robot's namespace::

    ros2 run drl_maca policy_node --ros-args -r __ns:=/robot_3 -p use_sim_time:=true
    python -m drl_maca.ros.policy_node --ros-args -r __ns:=/robot_3 -p model:=models/stage2

Topics (relative, so inside the namespace):

* ``scan`` (sensor_msgs/LaserScan, sensor-data QoS) -- any scanner; resampled onto the model's
  512 x 180 deg input with REP 117 handling (:mod:`drl_maca.ros.msgs`), re-projected to the
  model's laser origin when ``scanner_x`` / ``scanner_y`` / ``scanner_yaw`` put the scanner
  elsewhere (:mod:`drl_maca.sim.scan_reproject`).
* ``odom`` (nav_msgs/Odometry, best effort) -- pose for the goal, twist as velocity input.
* ``goal_pose`` (geometry_msgs/PoseStamped; transient-local *and* volatile readers).
* ``cmd_vel`` (geometry_msgs/Twist) -- published exactly once per received scan (plus zero
  commands from the watchdog and at shutdown).
* ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, absolute: the topic every ROS diagnostic
  tool reads; transient-local, so a monitor or recorder that joins late gets the latest) --
  every ``diagnostics_period`` and at once when the reason of the commands changes (no goal ->
  driving -> goal reached, a stop for bad input, ...): one status named after the node, its level
  (OK: no goal, driving or arrived; WARN: *stalled*, no progress towards the goal by
  ``stall_distance`` for ``stall_timeout``; ERROR: stopped for unusable or stale input), the
  reason of the last command as its message, and the goal, its distance, the time without
  progress and the node's counters as key-values; while the stall recovery acts the reason is
  ``recovering: spin`` or ``recovering: drive out``. The report is for a supervisor (an operator,
  a new goal); the node's own recovery (below) acts on a shorter stall of its own.

Goal frames (tf2 is not on PyPI, so no TF lookups): a goal whose ``frame_id`` is the odometry
frame (``odom`` parameter, else the Odometry messages' ``header.frame_id``), empty (taken as the
odometry frame, with a warning), or listed in ``goal_frame_aliases`` (frames known to coincide
with it, e.g. ``map`` in a simulator) is used as it is; a goal in the robot's base frame
(the Odometry ``child_frame_id``, e.g. ``base_link``) is transformed into the odometry frame
with the odometry pose at the time it is resolved. Any other frame is refused: an error is
logged, the previous goal is dropped and the robot stops. A goal that arrives before the first
odometry waits for it.

Safety: the published command is zero when there is no goal, when the goal is reached
(``||p - g|| < goal_tolerance``; the robot then stays stopped until a different goal arrives),
when the last usable scan or odometry is older than its time-out (a watchdog timer checks
every ``watchdog_period``; time is the node clock, i.e. simulated time with ``use_sim_time``),
when a message cannot be used (any malformed field; the reason is logged, throttled), and at
shutdown. Every command lies in ``[0, max_v] x [-max_w, max_w]`` and these never exceed the
model's action bounds. With ``shield`` (the default) every command of the learned policy passes
through the safety shield (:mod:`drl_maca.rl.shield`): the robot never drives into what its
newest scan sees (``robot_radius`` / ``robot_half_length`` / ``robot_half_width`` give its
footprint) and turns away where that holds it; ``shield:=false`` publishes the policy's own
actions (the paper). With ``recovery`` (the default; :mod:`drl_maca.rl.recovery`; only with the
shield, which its drive out goes through) a robot whose
goal distance has not fallen by ``recovery_stall_distance`` for ``recovery_stall_time`` spins in
place towards the open side of its scan until the way ahead is open, drives out straight for up
to ``recovery_drive_time`` and hands back to the policy (a stand-off of two robots that each
wait for the other never ends otherwise); its commands pass through the shield as the policy's
do. The 3-scan stack restarts (filled with the next scan) when a new goal is accepted and after
an unusable scan.
"""
from __future__ import annotations

import math
import sys
import time
from typing import Optional

import numpy as np
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.node import Node
from sensor_msgs.msg import LaserScan

from . import EXECUTORS, declare, exit_now, run_node
from . import qos
from .msgs import (LaserSpec, ScanError, ScanResampler, base_to_odom, goal_from_msg, goal_vel_obs,
                   odom_from_msg, push_scan, scan_to_model, stamp_to_sec, twist)

CONTROLLERS = ("learned", "straight")
#: A stamp further than this ahead of the node clock means mismatched clocks [s].
FUTURE_STAMP_TOLERANCE = 1.0
#: The stall recovery's parameters (``recovery_<field>``, RecoveryConfig fields) and their
#: descriptions; the other fields keep RecoveryConfig's defaults.
_RECOVERY_PARAMS = (
    ("stall_time", "time without recovery_stall_distance of progress towards the goal that starts a "
                   "recovery [s]"),
    ("stall_distance", "progress towards the goal that restarts the recovery's stall clock [m]"),
    ("spin_rate", "turning rate of the recovery's spin [rad/s] (at most max_w)"),
    ("open_range", "range that counts as open space [m]: the spin ends where every beam within "
                   "0.4 rad ahead reads it"),
    ("drive_speed", "speed of the drive out [m/s] (at most max_v)"),
    ("drive_time", "longest drive out [s]"),
)

#: Control period the shield assumes for its half-step heading [s] (the model's 10 Hz).
SHIELD_DT = 0.1
#: The same kind of warning is logged at most once per this many seconds [s].
LOG_THROTTLE = 2.0
#: Reasons of a zero command that mean the node cannot drive (diagnostics level ERROR).
STOP_ERRORS = ("no odometry", "odometry stale", "unusable scan", "stale input", "goal refused",
               "internal error", "non-finite action")


class StraightController:
    """Turn towards the goal and drive (``w = angle / 0.4 s``, ``v = v_max cos(angle)``, slowed
    to the goal distance per second); ignores the scan. For testing the plumbing without a
    trained model, never for collision avoidance."""

    v_max = 1.0
    w_max = 1.0
    laser: dict = {}

    def act(self, scans, goal, vel):
        dist, ang = float(goal[0, 0]), float(goal[0, 1])
        w = float(np.clip(ang / 0.4, -self.w_max, self.w_max))
        v = min(self.v_max * max(math.cos(ang), 0.0), dist)
        return np.array([[v, w]], dtype=np.float32)


class PolicyNode(Node):
    """One robot: subscribes scan / odom / goal_pose, publishes cmd_vel (see module doc)."""

    def __init__(self, node_name: str = "policy_node"):
        super().__init__(node_name)
        p = self._params = {}
        p["controller"] = declare(self, "controller", "learned",
                                  "learned: the trained policy; straight: turn to the goal and drive "
                                  "(ignores the scan; for plumbing tests only)")
        p["model"] = declare(self, "model", "",
                             "model directory (model.json + model.safetensors); empty: the shipped "
                             "model <share>/drl_maca/models/stage2")
        p["deterministic"] = declare(self, "deterministic", True,
                                     "true: the action mean; false: sample the policy's Gaussian")
        p["seed"] = declare(self, "seed", 0, "seed of the action sampling (deterministic=false)")
        p["threads"] = declare(self, "threads", 1, "inference threads (count)")
        p["goal_tolerance"] = declare(self, "goal_tolerance", 0.1,
                                      "goal reached when the distance is below this [m] (training "
                                      "arrival radius: 0.1 m)")
        p["scan_timeout"] = declare(self, "scan_timeout", 0.3,
                                    "stop when the last usable scan is older than this [s] (node "
                                    "clock; also the largest accepted age of a scan stamp)")
        p["odom_timeout"] = declare(self, "odom_timeout", 0.3,
                                    "stop when the last usable odometry is older than this [s]")
        p["check_stamps"] = declare(self, "check_stamps", True,
                                    "reject scans/odometry whose header stamp is older than the "
                                    "time-out (or > 1 s ahead) of the node clock; disable for "
                                    "sensors without synchronised clocks")
        p["odom_frame"] = declare(self, "odom_frame", "",
                                  "odometry frame; empty: the Odometry header.frame_id")
        p["goal_frame_aliases"] = declare(self, "goal_frame_aliases", "",
                                          "comma-separated frames taken as identical to the "
                                          "odometry frame (e.g. 'map' in a simulator)")
        p["scan_frame"] = declare(self, "scan_frame", "",
                                  "if not empty, scans in any other frame_id are refused")
        p["max_invalid_fraction"] = declare(self, "max_invalid_fraction", 0.5,
                                            "refuse a scan when more than this fraction (0..1) "
                                            "of its readings in the field of view are NaN or "
                                            "below range_min")
        p["watchdog_period"] = declare(self, "watchdog_period", 0.05,
                                       "period of the stale-input check [s] (wall clock)")
        p["executor"] = declare(self, "executor", "events",
                                "rclpy executor: events (EventsExecutor) or single "
                                "(SingleThreadedExecutor)")
        p["diagnostics_period"] = declare(self, "diagnostics_period", 1.0,
                                          "period of the /diagnostics status [s] (wall clock); "
                                          "0: publish none")
        p["stall_timeout"] = declare(self, "stall_timeout", 10.0,
                                     "report the robot stalled (diagnostics WARN) when its goal "
                                     "distance has not fallen by stall_distance for this long [s] "
                                     "(node clock); 0: never")
        p["stall_distance"] = declare(self, "stall_distance", 0.1,
                                      "progress towards the goal that counts against a stall [m]")
        self._validate_basic()
        self.executor_kind = p["executor"]

        self.controller = self._load_controller()
        self.v_bound = float(self.controller.v_max)
        self.w_bound = float(self.controller.w_max)
        p["max_v"] = declare(self, "max_v", self.v_bound,
                             f"largest forward velocity [m/s]; default and upper limit: the "
                             f"model's bound ({self.v_bound:g} m/s)")
        p["max_w"] = declare(self, "max_w", self.w_bound,
                             f"largest yaw rate magnitude [rad/s]; default and upper limit: the "
                             f"model's bound ({self.w_bound:g} rad/s)")
        self.max_v = self._bounded("max_v", self.v_bound)
        self.max_w = self._bounded("max_w", self.w_bound)

        self.spec = LaserSpec.from_model(getattr(self.controller, "laser", None))
        p["scanner_x"] = declare(self, "scanner_x", self.spec.offset,
                                 f"scanner position ahead of the robot centre [m]; default: the "
                                 f"model's laser mount ({self.spec.offset:g} m), where scans are "
                                 f"used as they are; a scanner elsewhere has its scans re-projected "
                                 f"to the model's laser origin")
        p["scanner_y"] = declare(self, "scanner_y", 0.0, "scanner position left of the robot centre [m]")
        p["scanner_yaw"] = declare(self, "scanner_yaw", 0.0,
                                   "direction of the scanner's zero angle relative to the robot "
                                   "heading [rad], counter-clockwise")
        self.mount = self._scanner_mount()
        self.resampler = ScanResampler(self.spec, mount=self.mount)
        p["fill_gaps"] = declare(self, "fill_gaps", 0,
                                 "close gaps of up to this many beams without a return in a "
                                 "surface (a real scanner's missing returns) before the policy "
                                 "sees the scan (beams; 0: off; drl_maca.sim.scan_gaps)")
        g = p["fill_gaps"]
        if isinstance(g, bool) or not isinstance(g, int) or g < 0:
            raise ValueError(f"parameter fill_gaps must be an integer >= 0 beams, got {g!r}")
        self._fill = None
        if g:  # imported only when used (drl_maca.sim loads numba)
            from drl_maca.sim.scan_gaps import fill_scan_gaps

            self._fill = fill_scan_gaps
        self.shield = self._make_shield()
        self.recovery = self._make_recovery()
        self.frames = int(getattr(self.controller, "frames", 3))
        self.aliases = {a.strip() for a in p["goal_frame_aliases"].split(",") if a.strip()}

        # --- state
        self._stack = np.zeros((self.frames, self.spec.num_beams), dtype=np.float32)
        self._stack_fresh = True
        self._odom = None
        self._odom_ok = False
        self._odom_frame = p["odom_frame"] or None
        self._odom_rx = -math.inf
        self._scan_rx = -math.inf
        self._goal: Optional[tuple] = None
        self._goal_key = None
        self._goal_reached = False
        self._pending_goal = None
        self._last_cmd = (0.0, 0.0)
        self._last_scan_key = None
        self._warned: dict = {}
        self._reason = "no goal"
        #: stall detection: the least goal distance so far [m], the node time it was reached [s],
        #: and the goal distance of the last command [m] (NaN: none yet)
        self._best_dist = math.inf
        self._best_t = -math.inf
        self._goal_dist = math.nan
        #: node time of the stall recovery's last step [s]
        self._recovery_t = -math.inf
        self.stats = {"scans": 0, "commands": 0, "refused_scans": 0, "refused_odom": 0,
                      "refused_goals": 0, "watchdog_stops": 0, "shield_slowed": 0, "shield_turned": 0,
                      "recoveries": 0}

        # --- graph
        self._cmd_msg = Twist()
        self.cmd_pub = self.create_publisher(Twist, "cmd_vel", qos.CMD)
        # Creation order = priority of simultaneously ready messages in the single-threaded
        # executor: a goal and an odometry message are handled before a scan that came with them.
        self.create_subscription(PoseStamped, "goal_pose", self._on_goal, qos.GOAL_LATCHED)
        self.create_subscription(PoseStamped, "goal_pose", self._on_goal, qos.GOAL_VOLATILE)
        self.create_subscription(Odometry, "odom", self._on_odom, qos.SENSOR_SUB)
        self.create_subscription(LaserScan, "scan", self._on_scan, qos.SENSOR_SUB)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(p["watchdog_period"], self._watchdog, clock=self._steady)
        self.diag_pub = None
        if p["diagnostics_period"] > 0:
            self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS)
            self.create_timer(p["diagnostics_period"], self._diagnostics, clock=self._steady)
        self.get_logger().info(
            f"ready: controller {p['controller']}"
            + (f" ({getattr(self.controller, 'backend', '?')} backend, model "
               f"{self._model_dir})" if p["controller"] == "learned" else "")
            + f", laser {self.spec.num_beams} beams / {math.degrees(self.spec.fov):.0f} deg / "
              f"{self.spec.range_max:g} m at {self.spec.offset:g} m ahead"
            + ("" if self.resampler.reprojector is None else
               f" (scanner at x {self.mount.x:g} m, y {self.mount.y:g} m, yaw {self.mount.yaw:g} rad: "
               f"scans re-projected)")
            + (f", gaps of up to {p['fill_gaps']} beams filled" if p["fill_gaps"] else "")
            + (f", safety shield on (horizon {self.shield[0].horizon:g} s, min gap "
               f"{self.shield[0].min_gap:g} m, {self.shield[1]})" if self.shield else ", safety shield off")
            + (f", stall recovery on (after {self.recovery.config.stall_time:g} s without progress)"
               if self.recovery is not None else ", stall recovery off"
               + (" (it drives out through the shield)" if p["recovery"] and self.shield is None
                     and p["controller"] == "learned" else ""))
            + f", max_v {self.max_v:g} m/s, max_w {self.max_w:g} rad/s")

    # ------------------------------------------------------------------ set-up
    def _validate_basic(self) -> None:
        p = self._params
        if p["controller"] not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {p['controller']!r}")
        if p["executor"] not in EXECUTORS:
            raise ValueError(f"executor must be one of {EXECUTORS}, got {p['executor']!r}")
        for key in ("goal_tolerance", "scan_timeout", "odom_timeout", "watchdog_period"):
            v = p[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"parameter {key} must be a positive number, got {v!r}")
        f = p["max_invalid_fraction"]
        if not (isinstance(f, (int, float)) and 0.0 <= f <= 1.0):
            raise ValueError(f"parameter max_invalid_fraction must be in [0, 1], got {f!r}")
        for key in ("diagnostics_period", "stall_timeout", "stall_distance"):
            v = p[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"parameter {key} must be a number >= 0 (0: off), got {v!r}")
        if not (isinstance(p["threads"], int) and p["threads"] >= 1):
            raise ValueError(f"parameter threads must be a positive integer, got {p['threads']!r}")

    def _load_controller(self):
        p = self._params
        if p["controller"] == "straight":
            self._model_dir = None
            return StraightController()
        from drl_maca.paths import default_model_dir
        from drl_maca.rl.policy import LearnedPolicy

        self._model_dir = p["model"] or str(default_model_dir())
        return LearnedPolicy(self._model_dir, deterministic=bool(p["deterministic"]),
                             seed=int(p["seed"]), threads=int(p["threads"]))

    def _scanner_mount(self):
        """The scanner's :class:`~drl_maca.sim.scan_reproject.ScannerMount`, or None where it is
        the model's own laser mount (then the simulator and its numba kernels are not loaded)."""
        p = self._params
        for key in ("scanner_x", "scanner_y", "scanner_yaw"):
            v = p[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"parameter {key} must be a finite number (metres / radians in the "
                                 f"robot's base frame), got {v!r}")
        x, y, yaw = float(p["scanner_x"]), float(p["scanner_y"]), float(p["scanner_yaw"])
        if abs(x - self.spec.offset) <= 1e-9 and abs(y) <= 1e-9 and abs(math.remainder(yaw, 2 * math.pi)) <= 1e-9:
            return None
        from drl_maca.sim.scan_reproject import ScannerMount

        return ScannerMount(x=x, y=y, yaw=yaw)

    def _make_shield(self):
        """``(ShieldConfig, Footprint)`` of the shield parameters, or None (``shield`` false or
        the straight controller)."""
        p = self._params
        p["shield"] = declare(self, "shield", True,
                              "pass the learned policy's commands through the safety shield "
                              "(drl_maca.rl.shield): never drive into what the newest scan sees; "
                              "false: the policy alone (the paper)")
        from drl_maca.rl.shield import Footprint, ShieldConfig

        d = ShieldConfig()
        p["shield_horizon"] = declare(self, "shield_horizon", d.horizon,
                                      "the robot keeps shield_min_gap to every scan point it drives "
                                      "towards for this long [s]")
        p["shield_min_gap"] = declare(self, "shield_min_gap", d.min_gap,
                                      "smallest gap between the footprint and a scan point [m]")
        p["shield_block_ratio"] = declare(self, "shield_block_ratio", d.block_ratio,
                                          "blocked (turn away) where the speed cap is below this "
                                          "fraction of the policy's v (0..1; 0: never turn)")
        p["shield_turn_rate"] = declare(self, "shield_turn_rate", d.turn_rate,
                                        "smallest turning rate away from the blocking point [rad/s]")
        p["robot_radius"] = declare(self, "robot_radius", 0.12,
                                    "footprint for the shield: a disc of this radius [m] (the "
                                    "training robot: 0.12), or the rounding of a box "
                                    "robot_half_length x robot_half_width")
        p["robot_half_length"] = declare(self, "robot_half_length", 0.0,
                                         "footprint: half length of a box body around the centre [m] "
                                         "(0 with robot_half_width 0: a disc)")
        p["robot_half_width"] = declare(self, "robot_half_width", 0.0,
                                        "footprint: half width of a box body around the centre [m]")
        if not isinstance(p["shield"], bool):
            raise ValueError(f"parameter shield must be true or false, got {p['shield']!r}")
        try:  # ShieldConfig and Footprint say which value is wrong and why
            config = ShieldConfig(horizon=p["shield_horizon"], min_gap=p["shield_min_gap"],
                                  block_ratio=p["shield_block_ratio"], turn_rate=p["shield_turn_rate"])
            footprint = Footprint(radius=p["robot_radius"], half_x=p["robot_half_length"],
                                  half_y=p["robot_half_width"])
        except ValueError as exc:
            raise ValueError(f"shield parameters: {exc}") from None
        if not p["shield"] or p["controller"] != "learned":
            return None
        s = self.spec
        angles = s.angle_min + s.angle_increment * np.arange(s.num_beams)
        return config, footprint, angles

    def _make_recovery(self):
        """The :class:`~drl_maca.rl.recovery.StallRecovery` of the recovery parameters (one
        robot), or None (``recovery`` false, the shield off -- the drive out goes through it --
        or the straight controller)."""
        from drl_maca.rl.recovery import RecoveryConfig, StallRecovery

        p, d = self._params, RecoveryConfig()
        p["recovery"] = declare(self, "recovery", True,
                                "stall recovery (drl_maca.rl.recovery; only with the shield, which its "
                                "drive out goes through): after recovery_stall_time without progress, "
                                "spin towards open space and drive out, then the policy again; false: "
                                "the policy's commands only")
        for field, text in _RECOVERY_PARAMS:
            p[f"recovery_{field}"] = declare(self, f"recovery_{field}", getattr(d, field), text)
        if not isinstance(p["recovery"], bool):
            raise ValueError(f"parameter recovery must be true or false, got {p['recovery']!r}")
        try:  # RecoveryConfig says which value is wrong and why
            config = RecoveryConfig(**{field: p[f"recovery_{field}"] for field, _ in _RECOVERY_PARAMS})
        except ValueError as exc:
            raise ValueError(f"recovery parameters: {exc}") from None
        if not p["recovery"] or p["controller"] != "learned" or self.shield is None:
            return None
        s = self.spec
        angles = s.angle_min + s.angle_increment * np.arange(s.num_beams)
        return StallRecovery(1, angles, config, v_max=max(self.max_v, 1e-6), w_max=max(self.max_w, 1e-6))

    def _recovered(self, v: float, w: float, goal, now: float):
        """``(v, w, reason)``: the policy's (v, w) through the stall recovery. After a pause
        longer than ``scan_timeout`` (the node stopped the robot for stale or unusable input),
        the stall clock starts again: the robot did not stall, it was stopped."""
        from drl_maca.rl.recovery import DRIVE, SPIN

        if now - self._recovery_t > self._params["scan_timeout"]:
            self.recovery.reset()
        self._recovery_t = now
        before = self.recovery.started
        out, mode = self.recovery.step(np.array([[v, w]]), goal[None], self._stack[-1:], now)
        self.stats["recoveries"] += self.recovery.started - before
        reason = {SPIN: "recovering: spin", DRIVE: "recovering: drive out"}.get(int(mode[0]), "driving")
        return float(out[0, 0]), float(out[0, 1]), reason

    def _shielded(self, v: float, w: float):
        """The learned policy's (v, w) through the shield (see :meth:`_make_shield`)."""
        from drl_maca.rl.shield import shield_actions

        config, footprint, angles = self.shield
        out, info = shield_actions(self._stack[-1:], np.array([[v, w]]), angles,
                                   laser_offset=self.spec.offset, range_max=self.spec.range_max,
                                   footprint=footprint, dt=SHIELD_DT, w_max=self.w_bound, config=config)
        self.stats["shield_slowed"] += int(info["slowed"][0])
        self.stats["shield_turned"] += int(info["turned"][0])
        return float(out[0, 0]), float(out[0, 1])

    def _bounded(self, key: str, bound: float) -> float:
        v = self._params[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
            raise ValueError(f"parameter {key} must be a number >= 0, got {v!r}")
        if v > bound:
            self.get_logger().warning(f"{key} {v:g} exceeds the model's bound {bound:g}; using {bound:g}")
            return bound
        return float(v)

    # ------------------------------------------------------------------ helpers
    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _warn(self, kind: str, text: str, level: str = "warning") -> None:
        t = time.monotonic()
        if t - self._warned.get(kind, -math.inf) >= LOG_THROTTLE:
            self._warned[kind] = t
            getattr(self.get_logger(), level)(text)

    def _publish(self, v: float, w: float, reason: str = "") -> None:
        if not (math.isfinite(v) and math.isfinite(w)):
            v, w, reason = 0.0, 0.0, "non-finite action"
        v = min(max(v, 0.0), self.max_v)
        w = min(max(w, -self.max_w), self.max_w)
        self.cmd_pub.publish(twist(v, w, self._cmd_msg))
        self._last_cmd = (v, w)
        changed = reason != self._reason
        self._reason = reason
        self.stats["commands"] += 1
        if changed and self.diag_pub is not None and reason != "shutdown":
            self._diagnostics()  # a state change is reported at once, not at the next period

    def _stamp_problem(self, stamp: float, now: float, timeout: float) -> Optional[str]:
        if not self._params["check_stamps"] or stamp <= 0.0 or now <= 0.0:
            return None
        age = now - stamp
        if age > timeout:
            hint = " (mismatched clocks? check use_sim_time)" if age > 1e3 else ""
            return f"stamp {age:.3f} s old (time-out {timeout:g} s){hint}"
        if age < -FUTURE_STAMP_TOLERANCE:
            return (f"stamp {-age:.3f} s ahead of the node clock (mismatched clocks? check "
                    "use_sim_time)")
        return None

    # ------------------------------------------------------------------ callbacks
    def _on_scan(self, msg: LaserScan) -> None:
        try:
            self._handle_scan(msg)
        except Exception as exc:  # noqa: BLE001 -- never die on a message
            self._stack_fresh = True
            self._warn("scan-exc", f"scan handling failed ({type(exc).__name__}: {exc}); stopping", "error")
            try:
                self._publish(0.0, 0.0, "internal error")
            except Exception:  # noqa: BLE001
                pass

    def _handle_scan(self, msg: LaserScan) -> None:
        self.stats["scans"] += 1
        now = self._now()
        stamp = stamp_to_sec(msg.header.stamp)
        key = (stamp, msg.header.frame_id)
        if stamp > 0.0 and key == self._last_scan_key:  # the same scan again (lockstep resend)
            self._publish(*self._last_cmd, self._reason)
            return
        problem = None
        want = self._params["scan_frame"]
        if want and msg.header.frame_id != want:
            problem = f"scan frame '{msg.header.frame_id}' is not scan_frame '{want}'"
        if problem is None:
            problem = self._stamp_problem(stamp, now, self._params["scan_timeout"])
        ranges = None
        if problem is None:
            try:
                ranges = scan_to_model(msg, self.resampler, self._params["max_invalid_fraction"])
            except ScanError as exc:
                problem = str(exc)
        if problem is not None:
            self.stats["refused_scans"] += 1
            self._stack_fresh = True
            self._warn("scan", f"unusable scan: {problem}; stopping")
            self._publish(0.0, 0.0, "unusable scan")
            return
        self._scan_rx = now
        self._last_scan_key = key
        if self._fill is not None:
            ranges = self._fill(ranges, self.spec.angle_min, self.spec.angle_increment,
                                self.spec.range_max, self._params["fill_gaps"])
        push_scan(self._stack, ranges, self._stack_fresh)
        self._stack_fresh = False
        self._publish(*self._decide(now))

    def _decide(self, now: float):
        if self._goal is None:
            return 0.0, 0.0, "no goal"
        if self._goal_reached:
            return 0.0, 0.0, "goal reached"
        od = self._odom
        if od is None or not self._odom_ok:
            self._warn("no-odom", "no usable odometry; stopping")
            return 0.0, 0.0, "no odometry"
        if now - self._odom_rx > self._params["odom_timeout"]:
            self._warn("odom-stale", f"odometry {now - self._odom_rx:.3f} s old; stopping")
            return 0.0, 0.0, "odometry stale"
        gx, gy = self._goal
        goal, vel = goal_vel_obs(gx, gy, od, self.v_bound, self.w_bound)
        dist = math.hypot(gx - od.x, gy - od.y)
        self._goal_dist = dist
        if dist <= self._best_dist - self._params["stall_distance"] or self._best_t == -math.inf:
            self._best_dist, self._best_t = dist, now
        if dist < self._params["goal_tolerance"]:
            self._goal_reached = True
            self.get_logger().info(f"goal ({gx:.3f}, {gy:.3f}) reached ({dist:.3f} m)")
            return 0.0, 0.0, "goal reached"
        action = self.controller.act(self._stack[None], goal[None], vel[None])
        v, w = float(action[0, 0]), float(action[0, 1])
        reason = "driving"
        if self.recovery is not None and math.isfinite(v) and math.isfinite(w):
            v, w, reason = self._recovered(v, w, goal, now)
        if self.shield is not None and math.isfinite(v) and math.isfinite(w):
            v, w = self._shielded(min(max(v, 0.0), self.max_v), w)
        return v, w, reason

    def _on_odom(self, msg: Odometry) -> None:
        try:
            od = odom_from_msg(msg)
            if self._odom_frame is not None and od.frame_id != self._odom_frame:
                raise ValueError(f"odometry in frame '{od.frame_id}', expected '{self._odom_frame}'")
            problem = self._stamp_problem(od.stamp, self._now(), self._params["odom_timeout"])
            if problem is not None:
                raise ValueError(problem)
        except Exception as exc:  # noqa: BLE001
            self.stats["refused_odom"] += 1
            self._odom_ok = False
            self._warn("odom", f"unusable odometry: {exc}; stopping")
            return
        if self._odom_frame is None:
            self._odom_frame = od.frame_id
        self._odom = od
        self._odom_ok = True
        self._odom_rx = self._now()
        if self._pending_goal is not None:
            self._resolve_goal()

    def _on_goal(self, msg: PoseStamped) -> None:
        try:
            frame, x, y, stamp = goal_from_msg(msg)
        except Exception as exc:  # noqa: BLE001
            self._refuse_goal(f"unusable goal: {exc}")
            return
        key = (frame, x, y, stamp)
        if key == self._goal_key:  # the same message through the second reader
            return
        self._goal_key = key
        self._pending_goal = (frame, x, y)
        if self._odom is not None:
            self._resolve_goal()

    def _refuse_goal(self, text: str) -> None:
        self.stats["refused_goals"] += 1
        self._goal = None
        self._pending_goal = None
        self.get_logger().error(text + "; stopping")
        try:
            self._publish(0.0, 0.0, "goal refused")
        except Exception:  # noqa: BLE001
            pass

    def _resolve_goal(self) -> None:
        frame, x, y = self._pending_goal
        od = self._odom
        odom_frame = self._odom_frame or od.frame_id
        if frame == "":
            self._warn("goal-frame", f"goal without frame_id: taken as the odometry frame '{odom_frame}'")
            g = (x, y)
        elif frame == odom_frame or frame in self.aliases:
            g = (x, y)
        elif od.child_frame_id and frame == od.child_frame_id:
            g = base_to_odom(x, y, od)
        else:
            self._refuse_goal(
                f"goal in frame '{frame}' refused: policy_node takes goals in the odometry frame "
                f"'{odom_frame}', the base frame '{od.child_frame_id}' or a frame listed in "
                "goal_frame_aliases (no tf2 lookups)")
            return
        self._pending_goal = None
        self._goal = g
        self._goal_reached = False
        self._best_dist, self._best_t, self._goal_dist = math.inf, -math.inf, math.nan
        if self.recovery is not None:
            self.recovery.reset()
        self._stack_fresh = True
        self.get_logger().info(f"new goal ({g[0]:.3f}, {g[1]:.3f}) in '{odom_frame}'")

    def _watchdog(self) -> None:
        try:
            if self._last_cmd == (0.0, 0.0):
                return
            stale = self._stale_inputs(self._now())
            if stale:
                self.stats["watchdog_stops"] += 1
                self._warn("watchdog", f"stale input ({', '.join(stale)}); stopping")
                self._publish(0.0, 0.0, "stale input")
        except Exception as exc:  # noqa: BLE001
            self._warn("watchdog-exc", f"watchdog failed: {exc}", "error")

    def _stale_inputs(self, now: float) -> list:
        """The inputs older than their time-out, e.g. ``["scan 0.812 s old"]`` (``"no scan yet"``
        before the first)."""
        stale = []
        for what, rx, key in (("scan", self._scan_rx, "scan_timeout"), ("odometry", self._odom_rx, "odom_timeout")):
            if now - rx > self._params[key]:
                stale.append(f"no {what} yet" if rx == -math.inf else f"{what} {now - rx:.3f} s old")
        return stale

    def stalled_for(self, now: float) -> float:
        """Seconds the robot has driven towards its goal without getting ``stall_distance``
        closer (0 when it is not driving, or before the first command of a goal)."""
        if self._reason != "driving" or self._best_t == -math.inf:
            return 0.0
        return max(now - self._best_t, 0.0)

    def status(self, now: float) -> tuple:
        """``(level, message, values)`` of the diagnostics status: level 0 OK / 1 WARN / 2 ERROR
        (DiagnosticStatus), the reason of the last command (plus the stall), key-value strings."""
        stall = self.stalled_for(now)
        timeout = self._params["stall_timeout"]
        stalled = timeout > 0 and stall >= timeout
        reason = self._reason
        # inputs a robot with a goal waits for (the watchdog acts only on a moving one)
        stale = self._stale_inputs(now) if self._goal is not None and not self._goal_reached else []
        if stale:
            level, message = 2, f"stopped: {', '.join(stale)}"
        elif reason in STOP_ERRORS:
            level, message = 2, f"stopped: {reason}"
        elif stalled:
            level, message = 1, f"stalled: no progress towards the goal for {stall:.1f} s"
        else:
            level, message = 0, reason
        goal = self._goal
        values = {
            "state": "stalled" if level == 1 else ("stale input" if stale else reason),
            "goal_x": "" if goal is None else f"{goal[0]:.3f}",
            "goal_y": "" if goal is None else f"{goal[1]:.3f}",
            "goal_distance": "" if not math.isfinite(self._goal_dist) else f"{self._goal_dist:.3f}",
            "no_progress_s": f"{stall:.1f}",
            "cmd_v": f"{self._last_cmd[0]:.3f}", "cmd_w": f"{self._last_cmd[1]:.3f}",
            "shield": "on" if self.shield is not None else "off",
            "recovery": "on" if self.recovery is not None else "off",
            **{k: str(v) for k, v in self.stats.items()},
        }
        return level, message, values

    def _diagnostics(self) -> None:
        try:
            now = self._now()
            level, message, values = self.status(now)
            st = DiagnosticStatus(level=bytes([level]), name=f"{self.get_fully_qualified_name()}: collision avoidance",
                                  message=message, hardware_id=self.get_namespace(),
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
            msg = DiagnosticArray(status=[st])
            msg.header.stamp = self.get_clock().now().to_msg()
            self.diag_pub.publish(msg)
            if level == 1:
                self._warn("stalled", f"{message} (goal distance {values['goal_distance']} m)")
        except Exception as exc:  # noqa: BLE001
            self._warn("diagnostics-exc", f"diagnostics failed: {exc}", "error")

    def close(self) -> None:
        """Publish a zero command (called at shutdown while the context is still valid)."""
        from rclpy.duration import Duration

        self._publish(0.0, 0.0, "shutdown")
        try:
            self.cmd_pub.wait_for_all_acked(Duration(seconds=0.3))
        except Exception:  # noqa: BLE001
            pass
        s = self.stats
        self.get_logger().info(
            f"stopped: {s['scans']} scans, {s['commands']} commands, refused "
            f"{s['refused_scans']} scans / {s['refused_odom']} odometry / {s['refused_goals']} "
            f"goals, {s['watchdog_stops']} watchdog stops, shield slowed {s['shield_slowed']} / "
            f"turned {s['shield_turned']} commands, {s['recoveries']} stall recoveries")


def main(args=None) -> int:
    """Entry point (``ros2 run drl_maca policy_node``); ends the process (see :func:`exit_now`)."""
    exit_now(run_node(PolicyNode, args, name="policy_node"))


if __name__ == "__main__":
    sys.exit(main())
