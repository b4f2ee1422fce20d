"""``sim_node``: the batched simulator (:class:`~drl_maca.sim.MultiRobotSim`, eval mode) as N ROS robots.

Run it::

    ros2 run drl_maca sim_node --ros-args -p scenario:=circle -p num_robots:=10 -p mode:=lockstep
    python -m drl_maca.ros.sim_node --ros-args -p scenario:=config/scenarios/corridor.yaml

Per robot ``i`` (topics relative to the node's namespace; frames ``<frame_prefix><i>/...``):

==========================  ===============================  ==========================================
topic                       type                             content
==========================  ===============================  ==========================================
``robot_<i>/scan``          sensor_msgs/LaserScan            newest simulated scan, frame ``.../base_scan``;
                                                             no hit = ``+inf`` (REP 117)
``robot_<i>/odom``          nav_msgs/Odometry                ground-truth pose in ``.../odom``, twist =
                                                             executed command (v, w) in ``.../base_link``
``robot_<i>/goal_pose``     geometry_msgs/PoseStamped        the goal in ``.../odom``; transient local,
                                                             re-published (new stamp) every episode
``robot_<i>/cmd_vel``       geometry_msgs/Twist (subscribed) linear.x = v, angular.z = w; clipped by the
                                                             simulator to its bounds, NaN/inf -> 0
``robot_<i>/step_info``     std_msgs/Float32MultiArray       per step the robot acted: ``[step, reward,
                                                             arrival, progress, collision, rotation,
                                                             terminated, truncated, outcome]``
``robot_<i>/episode``       std_msgs/String (JSON)           when the robot's episode ends: outcome,
                                                             steps, time, path length, return, start,
                                                             goal (transient local)
==========================  ===============================  ==========================================

Global: ``/clock`` (rosgraph_msgs/Clock, simulated time = steps x 0.1 s, monotonic across
episodes), ``/tf`` (``<prefix><i>/odom -> <prefix><i>/base_link`` every step) and ``/tf_static``
(``map -> <prefix><i>/odom`` identity, ``base_link -> base_scan`` at the laser offset) -- TF only
when ``tf2_msgs`` is importable (it is not among the PyPI ROS wheels; a full ROS install has it);
``markers`` (visualization_msgs/MarkerArray: obstacles, footprints coloured by state, goals,
trails, in ``map``); ``episode_summary`` (std_msgs/String JSON, transient local: every robot's
record when the whole episode has ended). ``outcome`` codes: 0 none, 1 arrived, 2 robot
collision, 3 obstacle collision, 4 timeout. Each robot's ``odom`` frame coincides with ``map``
(the scenario frame), so goals in ``map`` and in the robot's odometry frame are the same.

Timing modes (``mode``):

* ``realtime``: a wall-clock timer steps the world at ``rate_hz`` (10 Hz = real time). Each
  robot executes its latest command if it arrived within ``cmd_timeout``, else zero (safe).
* ``lockstep``: after publishing step ``k``'s observation the node waits until every robot it
  waits for has sent a ``cmd_vel`` (the first command received after the publication counts;
  a later one in the same step replaces it), or ``lockstep_timeout`` passed; then it steps.
  Robots that missed a deadline get zero for that step and are no longer waited for until they
  send again (a dead policy node costs one time-out, not one per step). Scans not answered
  within ``lockstep_resend`` are published again with the same stamp (the policy node answers
  a repeated stamp with its last command). Deterministic given the seed and deterministic
  policies, and as fast as the policies answer.

Before each episode's first step the node publishes the initial observation and, with
``wait_for_robots``, holds the world until every policy-driven robot has answered once (or
``start_timeout`` passed). ``wait_for_readers`` (for a recorder) makes that gate first wait
until every robot's ``scan`` and ``odom`` have that many matched readers besides its own policy
node, so the bag holds the episode from its first observation. In eval mode robots that end
freeze where they are; after ``episodes`` episodes (0 = forever) the world stays frozen and the
node keeps publishing.

Simulator modes (``sim_mode``): ``eval`` (the above) or ``train`` (for ``trainer_node``; needs
``mode:=lockstep``): ``MultiRobotSim(mode="train")`` over ``groups`` copies of the scenario,
each group re-drawn as soon as it has ended, no start gate, ``lockstep_timeout`` 0 (wait
forever) by default. After a re-draw the re-drawn robots' final odometry and scan (their state at
the end of the step) are published at the step's stamp, then their new goals and the next
observation one stamp later. Two more topics: ``sim_info`` (std_msgs/String JSON, transient
local: robots, groups, laser, ``session``) and ``train_step`` (JSON, transient local, after every
observation: ``step``, ``active``, ``new``, ``final_step``); see docs/ros_training.md.
"""
from __future__ import annotations

import functools
import json
import math
import sys
import time
import types

import numpy as np
from geometry_msgs.msg import Point, PoseStamped, Twist
from nav_msgs.msg import Odometry
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import LaserScan
from std_msgs.msg import ColorRGBA, Float32MultiArray, MultiArrayDimension, String
from visualization_msgs.msg import Marker, MarkerArray

from . import EXECUTORS, declare, exit_now, run_node
from . import qos
from .msgs import (LaserSpec, fill_odom, make_goal, make_odom, make_scan, make_transform,
                   ranges_array, rep117_ranges, sec_to_stamp, twist_to_vw)

try:  # not among the PyPI ROS 2 wheels; present in a full ROS install
    from tf2_msgs.msg import TFMessage
except ImportError:  # pragma: no cover - depends on the installation
    TFMessage = None

MODES = ("realtime", "lockstep")
SIM_MODES = ("eval", "train")
#: Field order of ``robot_<i>/step_info``.
STEP_INFO_FIELDS = ("step", "reward", "arrival", "progress", "collision", "rotation",
                    "terminated", "truncated", "outcome")
#: Period of the lockstep supervision timer [s].
LOCKSTEP_POLL = 0.005

_COLORS = {
    "active": (0.15, 0.45, 1.0), "arrived": (0.1, 0.8, 0.2), "robot_collision": (0.95, 0.1, 0.1),
    "obstacle_collision": (0.8, 0.1, 0.8), "timeout": (0.5, 0.5, 0.5), "noncooperative": (1.0, 0.55, 0.0),
}


def parse_scenario_args(text: str) -> dict:
    """The ``scenario_args`` parameter: generator options as ``key=value`` pairs separated by
    spaces or commas (values read as YAML scalars), or a YAML mapping ``{key: value, ...}``;
    '' = none."""
    import yaml

    text = (text or "").strip()
    if not text:
        return {}
    try:
        if text.startswith("{"):
            data = yaml.safe_load(text)
        else:
            data = {}
            for tok in text.replace(",", " ").split():
                key, sep, value = tok.partition("=")
                if not sep or not key:
                    raise ValueError(f"scenario_args: expected key=value, got {tok!r}")
                data[key] = yaml.safe_load(value)
    except yaml.YAMLError as exc:
        raise ValueError(f"scenario_args is not valid YAML: {exc}") from None
    if not isinstance(data, dict) or not all(isinstance(k, str) for k in data):
        raise ValueError(f"scenario_args must give option names and values, got {text!r}")
    return data


#: Per-robot state kept for a robot that is re-drawn inside a train-mode step.
_ENDED_FIELDS = ("pos", "theta", "vel_cmd", "steps", "path_length", "start", "goal", "radius")


@functools.lru_cache(maxsize=None)
def _train_mode_sim_class():
    from drl_maca.sim import MultiRobotSim

    class TrainModeSim(MultiRobotSim):
        """``MultiRobotSim(mode="train")`` that keeps, for every robot re-drawn inside a step
        (its group re-drawn, or the robot alone where the simulator respawns single robots),
        its state at the end of that step: pose, velocity and episode record, so the node can
        publish the robot's final observation and episode. ``ended``: robot -> dict."""

        def __init__(self, scenarios, seed: int = 0, config=None):
            self._stepping = False
            self.ended: dict = {}
            super().__init__(scenarios, seed=seed, mode="train", config=config)

        def step(self, actions):
            self.ended = {}
            self._stepping = True
            try:
                return super().step(actions)
            finally:
                self._stepping = False

        def _keep(self, lo: int, hi: int) -> None:
            st = self.state
            for i in range(lo, hi):
                if i not in self.ended:
                    rec = {k: np.copy(getattr(st, k)[i]) for k in _ENDED_FIELDS}
                    rec["outcome"] = int(self.outcome[i])
                    self.ended[i] = rec

        def _load_group(self, g, sc):
            if self._stepping:
                self._keep(int(self.grp_start[g]), int(self.grp_start[g + 1]))
            super()._load_group(g, sc)

        def _respawn(self, i):  # the single-robot re-draw, where the simulator has one
            if self._stepping:
                self._keep(int(i), int(i) + 1)
            return super()._respawn(i)

    return TrainModeSim


def TrainModeSim(scenarios, seed: int = 0, config=None):  # noqa: N802 -- a class factory
    """A train-mode simulator that remembers the state of auto-reset robots (see the class)."""
    return _train_mode_sim_class()(scenarios, seed=seed, config=config)


def _color(name: str, alpha: float = 0.9) -> ColorRGBA:
    r, g, b = _COLORS[name]
    return ColorRGBA(r=r, g=g, b=b, a=alpha)


class SimNode(Node):
    """N simulated robots on ROS topics (see module doc)."""

    def __init__(self, node_name: str = "sim_node"):
        super().__init__(node_name)
        from drl_maca.sim import OUTCOME_NAMES, MultiRobotSim, SimConfig
        from drl_maca.sim.scenario_io import resolve_scenario

        p = self._params = {}
        p["scenario"] = declare(self, "scenario", "circle",
                                "scenario registry name (e.g. circle, corridor) or path to a .yaml "
                                "scenario file")
        p["num_robots"] = declare(self, "num_robots", 0, "robot count (0: the scenario's default)")
        p["scenario_args"] = declare(self, "scenario_args", "",
                                     "options of a registered scenario's generator, 'key=value' "
                                     "pairs, e.g. 'side=5.0 min_trip=1.5 max_trip=3.0' for "
                                     "random_open (lengths in m); empty: none")
        p["groups"] = declare(self, "groups", 1,
                              "independent copies of the scenario (simulator groups) in one world "
                              "(count; robots are numbered group after group)")
        p["seed"] = declare(self, "seed", 0, "simulator seed (scenario draws, start jitter)")
        p["laser_offset"] = declare(self, "laser_offset", SimConfig().laser_offset,
                                    "laser mount ahead of each robot's centre [m]; set it to the "
                                    "policy's model.json laser.offset (0.04 for the shipped "
                                    "models/stage2, 0.08 for models/stage1)")
        p["laser_fov"] = declare(self, "laser_fov", SimConfig().fov,
                                 "field of view of each robot's laser [rad], centred on its heading "
                                 "(the policy's: pi; policy_node resamples or re-projects any other, "
                                 "trainer_node needs the model's)")
        p["laser_beams"] = declare(self, "laser_beams", SimConfig().num_beams,
                                   "beams per scan (count; the policy's: 512)")
        p["scan_noise"] = declare(self, "scan_noise", 0.0,
                                  "std of Gaussian range noise on every laser return [m] "
                                  "(0: exact ranges; SimConfig.scan_noise)")
        p["scan_dropout"] = declare(self, "scan_dropout", 0.0,
                                    "probability that a beam reports no return (reads range_max) "
                                    "in [0, 1) (0: none; SimConfig.scan_dropout)")
        p["jitter"] = declare(self, "jitter", -1.0,
                              "start-pose noise std [m] (negative: the scenario's default)")
        p["mode"] = declare(self, "mode", "realtime", "realtime (timer at rate_hz) or lockstep")
        p["sim_mode"] = declare(self, "sim_mode", "eval",
                                "eval: ended robots freeze, `episodes` episodes; train: a group is "
                                "re-drawn as soon as it has ended (MultiRobotSim mode='train', "
                                "for trainer_node; needs mode lockstep)")
        train = p["sim_mode"] == "train"
        p["rate_hz"] = declare(self, "rate_hz", 10.0,
                               "realtime: steps per wall-clock second [Hz] (10 = real time)")
        p["cmd_timeout"] = declare(self, "cmd_timeout", 0.3,
                                   "realtime: a command older than this is replaced by zero [s]")
        p["lockstep_timeout"] = declare(self, "lockstep_timeout", 0.0 if train else 1.0,
                                        "lockstep: step without the missing commands after this [s] "
                                        "(0: wait forever; default 0 with sim_mode train, else 1)")
        p["lockstep_resend"] = declare(self, "lockstep_resend", 0.25,
                                       "lockstep: re-publish unanswered scans after this [s]")
        p["lockstep_max_rate_hz"] = declare(self, "lockstep_max_rate_hz", 0.0,
                                            "lockstep: at most this many steps per second [Hz] "
                                            "(0: as fast as the commands arrive)")
        p["wait_for_robots"] = declare(self, "wait_for_robots", True,
                                       "hold each episode's first step until every policy-driven "
                                       "robot has sent a command")
        p["wait_for_readers"] = declare(self, "wait_for_readers", 0,
                                        "with wait_for_robots: also hold the first step until every "
                                        "robot's scan and odom have this many matched readers besides "
                                        "its policy node (1: a recorder) [readers]")
        p["start_timeout"] = declare(self, "start_timeout", 60.0,
                                     "start anyway after this [s] (0: wait forever)")
        p["episodes"] = declare(self, "episodes", 1, "episodes to run (0: forever; sim_mode eval)")
        p["frame_prefix"] = declare(self, "frame_prefix", "robot_",
                                    "robot i's frames are <frame_prefix><i>/odom, /base_link, "
                                    "/base_scan")
        p["map_frame"] = declare(self, "map_frame", "map", "scenario (world) frame")
        p["publish_tf"] = declare(self, "publish_tf", True,
                                  "publish /tf and /tf_static (needs tf2_msgs)")
        p["marker_rate_hz"] = declare(self, "marker_rate_hz", 5.0,
                                      "MarkerArray publications per wall-clock second [Hz] (0: off)")
        p["trail_length"] = declare(self, "trail_length", 100, "positions kept per robot trail (count)")
        p["executor"] = declare(self, "executor", "events",
                                "rclpy executor: events (EventsExecutor) or single")
        self._validate()
        self.executor_kind = p["executor"]
        self.lockstep = p["mode"] == "lockstep"
        self.train = train
        self.outcome_names = OUTCOME_NAMES

        kw = {"jitter": float(p["jitter"])} if p["jitter"] >= 0 else {}
        kw.update(parse_scenario_args(p["scenario_args"]))
        gen = resolve_scenario(p["scenario"], p["num_robots"] or None, **kw)
        gens = [gen] * int(p["groups"])
        sim_cfg = SimConfig(laser_offset=float(p["laser_offset"]), fov=float(p["laser_fov"]),
                            num_beams=int(p["laser_beams"]), scan_noise=float(p["scan_noise"]),
                            scan_dropout=float(p["scan_dropout"]))
        if self.train:
            self.sim = TrainModeSim(gens, seed=int(p["seed"]), config=sim_cfg)
        else:
            self.sim = MultiRobotSim(gens, seed=int(p["seed"]), mode="eval", config=sim_cfg)
        cfg = self.cfg = self.sim.config
        n = self.n = self.sim.num_robots
        self.dt = float(cfg.dt)
        self.spec = LaserSpec(num_beams=cfg.num_beams, fov=cfg.fov, range_max=cfg.range_max,
                              offset=cfg.laser_offset)
        self.controlled = self.sim.controlled.copy()

        pre = p["frame_prefix"]
        self.frames = [(f"{pre}{i}/odom", f"{pre}{i}/base_link", f"{pre}{i}/base_scan") for i in range(n)]
        self.scan_msgs = [make_scan(self.spec, self.frames[i][2], self.dt) for i in range(n)]
        self.odom_msgs = [make_odom(self.frames[i][0], self.frames[i][1]) for i in range(n)]

        # --- graph
        self.scan_pubs, self.odom_pubs, self.goal_pubs, self.info_pubs, self.ep_pubs = [], [], [], [], []
        for i in range(n):
            ns = f"robot_{i}"
            self.scan_pubs.append(self.create_publisher(LaserScan, f"{ns}/scan", qos.SENSOR_PUB))
            self.odom_pubs.append(self.create_publisher(Odometry, f"{ns}/odom", qos.SENSOR_PUB))
            self.goal_pubs.append(self.create_publisher(PoseStamped, f"{ns}/goal_pose", qos.GOAL_LATCHED))
            self.info_pubs.append(self.create_publisher(Float32MultiArray, f"{ns}/step_info", qos.STEP_INFO))
            self.ep_pubs.append(self.create_publisher(String, f"{ns}/episode", qos.EPISODE))
            self.create_subscription(Twist, f"{ns}/cmd_vel", lambda m, i=i: self._on_cmd(i, m), qos.CMD)
        self.clock_pub = self.create_publisher(ClockMsg, "/clock", qos.CLOCK)
        self.summary_pub = self.create_publisher(String, "episode_summary", qos.EPISODE)
        self.session = f"{time.time_ns():x}-{id(self) & 0xffff:x}"
        self.info_pub = self.create_publisher(String, "sim_info", qos.EPISODE)
        self.train_step_pub = (self.create_publisher(String, "train_step", qos.TRAIN_STEP)
                               if self.train else None)
        self.marker_pub = self.create_publisher(MarkerArray, "markers", qos.MARKERS)
        self.tf_enabled = bool(p["publish_tf"]) and TFMessage is not None
        if p["publish_tf"] and TFMessage is None:
            self.get_logger().info("tf2_msgs is not installed: /tf and /tf_static are not published "
                                   "(robot poses are on robot_<i>/odom)")
        if self.tf_enabled:
            self.tf_pub = self.create_publisher(TFMessage, "/tf", qos.TF)
            self.tf_static_pub = self.create_publisher(TFMessage, "/tf_static", qos.TF_STATIC)
            self.tf_static_pub.publish(TFMessage(transforms=self.static_transforms()))
        self._info_layout = [MultiArrayDimension(label=",".join(STEP_INFO_FIELDS),
                                                 size=len(STEP_INFO_FIELDS), stride=len(STEP_INFO_FIELDS))]

        # --- per-robot command state
        self.cmd = np.zeros((n, 2))
        self.cmd_rx = np.full(n, -math.inf)   # monotonic time of the latest command
        self.answered = np.zeros(n, dtype=bool)
        self.lagging = np.zeros(n, dtype=bool)
        self.returns = np.zeros(n)
        k = max(1, int(p["trail_length"]))
        self._trail = np.zeros((k, n, 2))
        self._trail_count = 0
        self.total_steps = 0
        self.episode = 0
        self.phase = "starting"
        self.finished = False  # run_node keeps spinning; True only if stepping failed fatally
        self.records: list = []
        self._last_step_mono = -math.inf
        self._new_rows = np.ones(n, dtype=bool)   # robots whose episode begins at this stamp
        self._final_step = None                   # stamp step of their final observation

        self.obs = self.sim.reset()
        self.info_pub.publish(String(data=json.dumps(self.sim_info())))
        self._begin_episode()

        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        if self.lockstep:
            self.create_timer(LOCKSTEP_POLL, self._lockstep_poll, clock=self._steady)
        else:
            self.create_timer(1.0 / p["rate_hz"], self._realtime_tick, clock=self._steady)
        if p["marker_rate_hz"] > 0:
            self.create_timer(1.0 / p["marker_rate_hz"], self._publish_markers_safe, clock=self._steady)
        self.get_logger().info(
            f"{self.sim.group_names[0]}: {n} robots ({int(self.controlled.sum())} policy-driven) in "
            f"{len(gens)} group(s), sim_mode {p['sim_mode']}, "
            f"mode {p['mode']}" + ("" if self.lockstep else f" at {p['rate_hz']:g} Hz")
            + f", laser {cfg.num_beams} beams / {math.degrees(cfg.fov):g} deg at {cfg.laser_offset:g} m "
              f"ahead, TF {'on' if self.tf_enabled else 'off'}")

    # ------------------------------------------------------------------ set-up
    def _validate(self) -> None:
        p = self._params
        if p["mode"] not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {p['mode']!r}")
        if p["sim_mode"] not in SIM_MODES:
            raise ValueError(f"sim_mode must be one of {SIM_MODES}, got {p['sim_mode']!r}")
        if p["sim_mode"] == "train" and p["mode"] != "lockstep":
            raise ValueError("sim_mode train needs mode lockstep (the trainer answers every step)")
        if not (isinstance(p["groups"], int) and not isinstance(p["groups"], bool) and p["groups"] >= 1):
            raise ValueError(f"parameter groups must be an integer >= 1, got {p['groups']!r}")
        if p["executor"] not in EXECUTORS:
            raise ValueError(f"executor must be one of {EXECUTORS}, got {p['executor']!r}")
        for key in ("rate_hz", "cmd_timeout", "lockstep_resend"):
            v = p[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ValueError(f"parameter {key} must be a positive number, got {v!r}")
        for key in ("lockstep_timeout", "lockstep_max_rate_hz", "start_timeout", "marker_rate_hz",
                    "laser_offset"):
            v = p[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"parameter {key} must be a number >= 0, got {v!r}")
        v = p["laser_fov"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0 < v < 2 * math.pi):
            raise ValueError(f"parameter laser_fov must be in (0, 2 pi) rad, got {v!r}")
        if not (isinstance(p["laser_beams"], int) and not isinstance(p["laser_beams"], bool)
                and p["laser_beams"] >= 2):
            raise ValueError(f"parameter laser_beams must be an integer >= 2, got {p['laser_beams']!r}")
        v = p["scan_noise"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
            raise ValueError(f"parameter scan_noise must be a std >= 0 m, got {v!r}")
        v = p["scan_dropout"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0 <= v < 1):
            raise ValueError(f"parameter scan_dropout must be a probability in [0, 1), got {v!r}")
        for key in ("num_robots", "episodes", "trail_length", "wait_for_readers"):
            if not (isinstance(p[key], int) and p[key] >= 0):
                raise ValueError(f"parameter {key} must be an integer >= 0, got {p[key]!r}")

    def static_transforms(self) -> list:
        """``map -> <prefix><i>/odom`` (identity) and ``base_link -> base_scan`` per robot."""
        out = []
        for odom, base, scan in self.frames:
            out.append(make_transform(self._params["map_frame"], odom, 0.0, 0.0, 0.0, 0.0))
            out.append(make_transform(base, scan, 0.0, self.spec.offset, 0.0, 0.0))
        return out

    def dynamic_transforms(self, t: float) -> list:
        """``<prefix><i>/odom -> <prefix><i>/base_link`` of every robot at time ``t``."""
        st = self.sim.state
        return [make_transform(self.frames[i][0], self.frames[i][1], t, st.pos[i, 0], st.pos[i, 1],
                               st.theta[i]) for i in range(self.n)]

    @property
    def sim_time(self) -> float:
        return self.total_steps * self.dt

    def sim_info(self) -> dict:
        """What a trainer needs to know about this world (published on ``sim_info``)."""
        cfg, sim = self.cfg, self.sim
        return {
            "session": self.session, "sim_mode": self._params["sim_mode"],
            "mode": self._params["mode"], "scenario": str(self._params["scenario"]),
            "seed": int(self._params["seed"]), "num_robots": int(self.n),
            "controlled": [bool(c) for c in self.controlled],
            "group": [int(g) for g in sim.group], "group_names": list(sim.group_names),
            "dt": self.dt, "v_max": float(cfg.v_max), "w_max": float(cfg.w_max),
            "frames": int(cfg.frames),
            "laser": {"beams": int(cfg.num_beams), "fov_rad": float(cfg.fov),
                      "range_max": float(cfg.range_max), "offset": float(cfg.laser_offset),
                      "scan_noise": float(cfg.scan_noise), "scan_dropout": float(cfg.scan_dropout)},
        }

    def _publish_train_step(self) -> None:
        """train mode: the stamp step of the observation just published, the robots that act
        on it, the robots whose episode begins with it and where their final observation was."""
        active = np.flatnonzero(self.controlled & self.sim.active).tolist()
        data = {"session": self.session, "step": int(self.total_steps), "active": active,
                "new": np.flatnonzero(self._new_rows).tolist(), "final_step": self._final_step}
        self.train_step_pub.publish(String(data=json.dumps(data)))

    # ------------------------------------------------------------------ publishing
    def _publish_observation(self, rows=None) -> None:
        """/clock, odometry (+ TF), then scans, all stamped with the current simulated time."""
        t = self.sim_time
        if rows is None:
            self.clock_pub.publish(ClockMsg(clock=sec_to_stamp(t)))
        st = self.sim.state
        idx = range(self.n) if rows is None else np.flatnonzero(rows)
        for i in idx:
            fill_odom(self.odom_msgs[i], t, st.pos[i, 0], st.pos[i, 1], st.theta[i],
                      st.vel_cmd[i, 0], st.vel_cmd[i, 1])
            self.odom_pubs[i].publish(self.odom_msgs[i])
        if rows is None and self.tf_enabled:
            self.tf_pub.publish(TFMessage(transforms=self.dynamic_transforms(t)))
        scans = rep117_ranges(self.obs.scans[:, -1, :], self.spec.range_max)
        for i in idx:
            msg = self.scan_msgs[i]
            sec_to_stamp(t, msg.header.stamp)
            msg.ranges = ranges_array(scans[i])
            self.scan_pubs[i].publish(msg)
        if rows is None and self.train:
            self._publish_train_step()

    def _publish_final_observation(self, rows: np.ndarray, final_obs, ended: dict) -> None:
        """train mode: odometry and scan of the re-drawn robots as they were at the end of the
        step (before the re-draw), stamped with the step's time."""
        t = self.sim_time
        scans = rep117_ranges(final_obs.scans[:, -1, :], self.spec.range_max)
        for i in np.flatnonzero(rows):
            e = ended[int(i)]
            fill_odom(self.odom_msgs[i], t, e["pos"][0], e["pos"][1], e["theta"],
                      e["vel_cmd"][0], e["vel_cmd"][1])
            self.odom_pubs[i].publish(self.odom_msgs[i])
            msg = self.scan_msgs[i]
            sec_to_stamp(t, msg.header.stamp)
            msg.ranges = ranges_array(scans[i])
            self.scan_pubs[i].publish(msg)

    def _publish_goals(self, rows=None) -> None:
        t = self.sim_time
        st = self.sim.state
        for i in (range(self.n) if rows is None else np.flatnonzero(rows)):
            gx, gy = st.goal[i]
            yaw = math.atan2(gy - st.start[i, 1], gx - st.start[i, 0])
            self.goal_pubs[i].publish(make_goal(self.frames[i][0], t, gx, gy, yaw))

    def _robot_record(self, i: int, ended: dict = None) -> dict:
        """Robot i's episode record; ``ended``: its state before a train-mode re-draw."""
        if ended is None:
            st, k, out = self.sim.state, i, int(self.sim.outcome[i])
        else:  # one robot's fields
            st = types.SimpleNamespace(**{f: np.asarray(ended[f])[None] for f in _ENDED_FIELDS})
            k, out = 0, int(ended["outcome"])
        return {
            "robot": i, "episode": self.episode, "controlled": bool(self.controlled[i]),
            "outcome": self.outcome_names[out], "outcome_code": out,
            "terminated": out in (1, 2, 3), "truncated": out == 4,
            "steps": int(st.steps[k]), "time_s": round(float(st.steps[k]) * self.dt, 6),
            "path_length_m": float(st.path_length[k]), "return": float(self.returns[i]),
            "start": [float(v) for v in st.start[k]], "goal": [float(v) for v in st.goal[k]],
            "radius": float(st.radius[k]),
        }

    # ------------------------------------------------------------------ episodes
    def _begin_episode(self) -> None:
        if self.episode > 0:  # a new stamp, so that no node takes the first scan for a repeat
            self.total_steps += 1
        self._goals_acked = False
        self.returns[:] = 0.0
        self.answered[:] = False
        self.lagging[:] = False
        self.cmd[:] = 0.0
        self.cmd_rx[:] = -math.inf
        self._trail_count = 0
        self._ep_step0 = self.total_steps
        self._ep_wall0 = time.monotonic()
        self._ep_run0 = None
        self.records = []
        self._timing = {"missed_commands": 0, "late_steps": 0, "max_step_interval_s": 0.0}
        self._last_step_mono = -math.inf
        self._publish_goals()
        self._publish_markers_safe(clear=True)
        # train mode: no start gate, the lockstep wait holds the world until the trainer answers
        self.phase = "starting" if self._params["wait_for_robots"] and not self.train else "running"
        self._start_mono = time.monotonic()
        self._publish_observation()
        self._mark_published()
        self.get_logger().info(f"episode {self.episode} begins ({self.phase})")

    def _end_episode(self) -> None:
        recs = [self._robot_record(i) for i in range(self.n)]
        counts = {}
        for r in recs:
            if r["controlled"]:
                counts[r["outcome"]] = counts.get(r["outcome"], 0) + 1
        summary = {
            "episode": self.episode, "scenario": self.sim.group_names[0],
            "num_robots": self.n, "mode": self._params["mode"], "seed": self._params["seed"],
            "dt": self.dt, "v_max": float(self.cfg.v_max), "w_max": float(self.cfg.w_max),
            "arrival_radius": float(self.cfg.arrival_radius),
            "steps": self.total_steps - self._ep_step0,
            "sim_time_s": round((self.total_steps - self._ep_step0) * self.dt, 6),
            # wall-clock time from the first to the last step, and the wait before the first
            "wall_time_s": time.monotonic() - (self._ep_run0 or self._ep_wall0),
            "start_wait_s": (self._ep_run0 or self._ep_wall0) - self._ep_wall0, "counts": counts,
            # realtime: commands not renewed between two steps (robot, step) pairs, steps that came
            # more than 1.5 periods after the previous one, and the longest step interval
            "timing": dict(self._timing), "robots": recs,
        }
        self.summary_pub.publish(String(data=json.dumps(summary)))
        self.get_logger().info(
            f"episode {self.episode} ended after {summary['steps']} steps "
            f"({summary['wall_time_s']:.1f} s wall after {summary['start_wait_s']:.1f} s waiting for "
            f"the robots): {counts}")
        self._publish_markers_safe()
        self.episode += 1
        eps = self._params["episodes"]
        if eps == 0 or self.episode < eps:
            self.obs = self.sim.reset()
            self._begin_episode()
        else:
            self.phase = "finished"

    # ------------------------------------------------------------------ commands
    def _on_cmd(self, i: int, msg: Twist) -> None:
        try:
            v, w = twist_to_vw(msg)
            if (v, w) != (msg.linear.x, msg.angular.z):
                self.get_logger().warning(f"robot_{i}: non-finite cmd_vel replaced by 0",
                                          throttle_duration_sec=2.0)
            self.cmd[i] = (v, w)
            self.cmd_rx[i] = time.monotonic()
            self.answered[i] = True
            self.lagging[i] = False
            if self.lockstep and self.phase == "running" and self._ready():
                self._lockstep_advance()
        except Exception as exc:  # noqa: BLE001 -- never die on a message
            self.get_logger().error(f"robot_{i}: cmd_vel handling failed: {exc}",
                                    throttle_duration_sec=2.0)

    def _mark_published(self) -> None:
        self.answered[:] = False
        self._wait_mono = time.monotonic()
        self._resend_mono = self._wait_mono + self._params["lockstep_resend"]

    def _wait_set(self) -> np.ndarray:
        driving = self.controlled & (self.sim.active if self.phase == "running" else True)
        waited = driving & ~self.lagging
        return waited if waited.any() else driving

    def _ready(self) -> bool:
        waited = self._wait_set()
        if self.phase == "starting":
            return bool(np.all(self.answered[self.controlled]))
        return bool(np.all(self.answered[waited]))

    # ------------------------------------------------------------------ stepping
    def _step(self, actions: np.ndarray) -> None:
        if self._ep_run0 is None:
            self._ep_run0 = time.monotonic()
        try:
            obs, reward, term, trunc, info = self.sim.step(actions)
        except Exception as exc:  # noqa: BLE001
            self.get_logger().error(f"simulator step failed: {type(exc).__name__}: {exc}")
            self.phase = "finished"
            return
        self.obs = obs
        self.total_steps += 1
        self._last_step_mono = time.monotonic()
        self.returns += reward
        valid = info["valid"]
        terms = info["reward_terms"]
        outcome = info["outcome"]
        for i in np.flatnonzero(valid):
            data = [float(self.total_steps), float(reward[i]), float(terms["arrival"][i]),
                    float(terms["progress"][i]), float(terms["collision"][i]),
                    float(terms["rotation"][i]), float(term[i]), float(trunc[i]), float(outcome[i])]
            msg = Float32MultiArray(data=data)
            msg.layout.dim = self._info_layout
            self.info_pubs[i].publish(msg)
        reset = np.zeros(self.n, dtype=bool)
        ended = getattr(self.sim, "ended", {}) if self.train else {}
        for g in info["reset_groups"]:
            reset[self.sim.grp_start[g]:self.sim.grp_start[g + 1]] = True
        reset[np.asarray(info.get("reset_robots", []), dtype=np.int64)] = True
        if not all(int(i) in ended for i in np.flatnonzero(reset)):
            self.get_logger().error("the simulator re-drew robots without the node seeing their "
                                    "final state (MultiRobotSim internals changed?)")
            self.phase = "finished"
            return
        for i in np.flatnonzero(term | trunc):
            e = ended.get(int(i)) if reset[i] else None
            rec = self._robot_record(int(i), e)
            self.ep_pubs[i].publish(String(data=json.dumps(rec)))
        k = self._trail.shape[0]
        self._trail[self._trail_count % k] = self.sim.state.pos
        self._trail_count += 1
        if self.train:
            self.returns[term | trunc] = 0.0
            self._new_rows = reset
            self._final_step = None
            if reset.any():
                # final observation of the re-drawn robots at this step's stamp, then their new
                # episode one stamp later (so no reader takes the new first scan for a repeat)
                self._publish_final_observation(reset, info["final_obs"], ended)
                self._final_step = int(self.total_steps)
                self.total_steps += 1
                self._publish_goals(reset)
        self._publish_observation()
        self._mark_published()
        if not self.train and self.sim.all_done:
            self._end_episode()

    def _begin_running(self) -> None:
        missing = self.controlled & ~self.answered
        if missing.any():
            self.lagging |= missing
            self.get_logger().warning(
                f"starting without commands from robots {np.flatnonzero(missing).tolist()[:20]} "
                f"(start_timeout {self._params['start_timeout']:g} s)")
        self.phase = "running"

    def _goals_delivered(self) -> bool:
        """Every policy-driven robot's goal_pose has a reader that acknowledged the goal."""
        from rclpy.duration import Duration

        zero = Duration(seconds=0)
        for i in np.flatnonzero(self.controlled):
            pub = self.goal_pubs[i]
            if pub.get_subscription_count() == 0 or not pub.wait_for_all_acked(zero):
                return False
        return True

    def _readers_matched(self) -> bool:
        """Every robot's scan and odom publishers have ``wait_for_readers`` matched readers
        besides its policy node (policy-driven robots need one more)."""
        extra = self._params["wait_for_readers"]
        if extra == 0:
            return True
        for i in range(len(self.scan_pubs)):
            need = extra + int(self.controlled[i])
            if self.scan_pubs[i].get_subscription_count() < need or \
                    self.odom_pubs[i].get_subscription_count() < need:
                return False
        return True

    def _start_gate(self) -> bool:
        """True when the episode may start: every goal was delivered (and every observation has
        its ``wait_for_readers``), then every policy-driven robot answered an observation
        published after that (so its first command already knows the goal); or
        ``start_timeout`` passed."""
        now = time.monotonic()
        timeout = self._params["start_timeout"]
        if timeout > 0 and now - self._start_mono > timeout:
            self._begin_running()
            return True
        if not self._goals_acked:
            if self._goals_delivered() and self._readers_matched():
                self._goals_acked = True
                self._publish_observation()
                self._mark_published()
            return False
        if self._ready():
            self.phase = "running"
            return True
        return False

    def _realtime_tick(self) -> None:
        try:
            if self.phase == "starting":
                if not self._start_gate():
                    self._publish_observation()  # same stamps: late nodes get the first scan
                    return
            if self.phase == "finished":
                self._publish_observation()
                return
            now = time.monotonic()
            fresh = (now - self.cmd_rx) <= self._params["cmd_timeout"]
            if self._last_step_mono > -math.inf:
                interval = now - self._last_step_mono
                self._timing["max_step_interval_s"] = max(self._timing["max_step_interval_s"], interval)
                self._timing["late_steps"] += int(interval > 1.5 / self._params["rate_hz"])
                driving = self.controlled & self.sim.active
                self._timing["missed_commands"] += int(np.sum(driving & (self.cmd_rx < self._last_step_mono)))
            actions = np.where(fresh[:, None], self.cmd, 0.0)
            self._step(actions)
        except Exception as exc:  # noqa: BLE001
            self.get_logger().error(f"tick failed: {type(exc).__name__}: {exc}",
                                    throttle_duration_sec=2.0)

    def _lockstep_advance(self) -> None:
        p = self._params
        if p["lockstep_max_rate_hz"] > 0 and \
                time.monotonic() - self._last_step_mono < 1.0 / p["lockstep_max_rate_hz"]:
            return  # the poll timer steps when the interval has passed
        if self.phase == "starting":
            self.phase = "running"
        actions = np.where(self.answered[:, None], self.cmd, 0.0)
        self._step(actions)

    def _lockstep_poll(self) -> None:
        try:
            if self.phase == "finished":
                return
            now = time.monotonic()
            if self.phase == "starting":
                if self._start_gate():
                    self._lockstep_advance()
                elif now >= self._resend_mono:
                    self._publish_observation()
                    self._resend_mono = now + self._params["lockstep_resend"]
                return
            if self._ready():
                self._lockstep_advance()
                return
            waited = self._wait_set()
            timeout = self._params["lockstep_timeout"]
            if timeout > 0 and now - self._wait_mono > timeout:
                late = waited & ~self.answered
                self.lagging |= late
                self.get_logger().warning(
                    f"step {self.total_steps}: no command from robots "
                    f"{np.flatnonzero(late).tolist()[:20]} within "
                    f"{self._params['lockstep_timeout']:g} s; they get zero and are not waited for "
                    "until they answer again", throttle_duration_sec=2.0)
                self._lockstep_advance()
            elif now >= self._resend_mono:
                self._publish_observation(rows=waited & ~self.answered)
                self._resend_mono = now + self._params["lockstep_resend"]
        except Exception as exc:  # noqa: BLE001
            self.get_logger().error(f"lockstep poll failed: {type(exc).__name__}: {exc}",
                                    throttle_duration_sec=2.0)

    # ------------------------------------------------------------------ markers
    def _publish_markers_safe(self, clear: bool = False) -> None:
        try:
            if self._params["marker_rate_hz"] > 0:
                self.marker_pub.publish(self.markers(clear))
        except Exception as exc:  # noqa: BLE001
            self.get_logger().error(f"markers failed: {exc}", throttle_duration_sec=5.0)

    def markers(self, clear: bool = False) -> MarkerArray:
        """Obstacles, footprints (coloured by state), goals and trails, in the map frame."""
        frame = self._params["map_frame"]
        stamp = sec_to_stamp(self.sim_time)
        out = []
        if clear:
            m = Marker(action=Marker.DELETEALL)
            m.header.frame_id = frame
            out.append(m)

        def new(ns, mid, mtype):
            m = Marker(ns=ns, id=mid, type=mtype, action=Marker.ADD)
            m.header.frame_id = frame
            m.header.stamp = stamp
            m.pose.orientation.w = 1.0
            return m

        sc = self.sim.scenarios[0]
        segs = sc.all_segments()
        if len(segs):
            m = new("obstacles", 0, Marker.LINE_LIST)
            m.scale.x = 0.05
            m.color = ColorRGBA(r=0.2, g=0.2, b=0.2, a=1.0)
            m.points = [Point(x=float(s[a]), y=float(s[a + 1])) for s in segs for a in (0, 2)]
            out.append(m)
        for k, (cx, cy, cr) in enumerate(sc.circles):
            m = new("obstacles", 1 + k, Marker.CYLINDER)
            m.pose.position.x, m.pose.position.y, m.pose.position.z = float(cx), float(cy), 0.25
            m.scale.x = m.scale.y = 2.0 * float(cr)
            m.scale.z = 0.5
            m.color = ColorRGBA(r=0.3, g=0.3, b=0.3, a=1.0)
            out.append(m)
        st = self.sim.state
        k = self._trail.shape[0]
        count = min(self._trail_count, k)
        order = [(self._trail_count - count + j) % k for j in range(count)]
        for i in range(self.n):
            if not self.controlled[i]:
                state = "noncooperative"
            elif self.sim.active[i]:
                state = "active"
            else:
                state = self.outcome_names[int(self.sim.outcome[i])]
                state = state if state in _COLORS else "active"
            if st.shape[i] == 0:
                m = new("robots", i, Marker.CYLINDER)
                m.pose.position.x, m.pose.position.y = float(st.pos[i, 0]), float(st.pos[i, 1])
                m.pose.position.z = 0.1
                m.scale.x = m.scale.y = 2.0 * float(st.radius[i])
                m.scale.z = 0.2
            else:
                m = new("robots", i, Marker.LINE_STRIP)
                m.scale.x = 0.03
                pts = st.polyw[i, : int(st.nverts[i])]
                m.points = [Point(x=float(a), y=float(b)) for a, b in np.vstack([pts, pts[:1]])]
            m.color = _color(state)
            out.append(m)
            g = new("goals", i, Marker.SPHERE)
            g.pose.position.x, g.pose.position.y = float(st.goal[i, 0]), float(st.goal[i, 1])
            g.scale.x = g.scale.y = g.scale.z = 0.15
            g.color = _color(state, 0.5)
            out.append(g)
            if count >= 2:
                tr = new("trails", i, Marker.LINE_STRIP)
                tr.scale.x = 0.02
                tr.color = _color(state, 0.6)
                tr.points = [Point(x=float(self._trail[j, i, 0]), y=float(self._trail[j, i, 1])) for j in order]
                out.append(tr)
        return MarkerArray(markers=out)


def main(args=None) -> int:
    """Entry point (``ros2 run drl_maca sim_node``); ends the process (see :func:`exit_now`)."""
    exit_now(run_node(SimNode, args, name="sim_node"))


if __name__ == "__main__":
    sys.exit(main())
