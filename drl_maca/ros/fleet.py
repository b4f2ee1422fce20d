"""``drl-maca fleet``: the simulator and one policy node per robot as separate ROS 2 processes.

What ``ros2 launch drl_maca fleet.launch.py`` does in a full ROS install, for this environment
(no launch package)::

    drl-maca fleet --scenario circle --robots 10 [--model DIR] [--mode lockstep|realtime]
                   [--timeout S] [--record FILE | --no-record]

It starts ``python -m drl_maca.ros.sim_node`` and, for every policy-driven robot ``i``,
``python -m drl_maca.ros.policy_node --ros-args -r __ns:=/robot_<i> -p use_sim_time:=true ...``
(real OS processes talking over DDS), waits until the simulator publishes the episode summary
(``/episode_summary``), prints the paper's metrics (:mod:`drl_maca.eval.metrics`) and stops
every process: SIGINT, then SIGTERM, then SIGKILL, each after a grace period. The children ask
the kernel to be terminated if this process dies (``DRL_MACA_PARENT_PID``), so none is left
behind. Their output goes to ``<log dir>/<name>.log`` (a temporary directory unless
``--log-dir``).

The run is recorded by default (:mod:`drl_maca.ros.recorder`, a separate process started first
and stopped last; the simulator starts once the recorder has matched every policy node's
publishers and holds its first step until the recorder reads every robot's scan and odometry,
so the bag holds the whole run) into ``out/fleet_<timestamp>.mcap`` or ``--record FILE``;
the end of the run prints where the bag is and the ``drl-maca replay`` command that scores it.
``--no-record`` turns recording off.

Exit status: 0 when an episode completed (whatever its outcome), 1 when it did not (time-out,
the simulator died), 2 for usage errors (e.g. no model), 130 when interrupted.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

#: Grace periods of the shutdown sequence [s]: after SIGINT, after SIGTERM (then SIGKILL).
STOP_GRACE = (10.0, 5.0)


def build_parser() -> argparse.ArgumentParser:
    from drl_maca.eval.policies import add_scan_error_arguments, add_scanner_arguments

    ap = argparse.ArgumentParser(
        prog="drl-maca fleet",
        description="Run sim_node and one policy_node process per robot over ROS 2, wait for the "
                    "episode to end, print the paper's metrics.")
    ap.add_argument("--scenario", default="circle", help="scenario name or .yaml file (default circle)")
    ap.add_argument("--robots", type=int, default=None, help="robot count (default: the scenario's)")
    ap.add_argument("--model", default=None, help="model directory (default: the shipped models/stage2)")
    ap.add_argument("--controller", choices=("learned", "straight"), default="learned",
                    help="learned (default) or straight (turn-and-drive, ignores the laser; plumbing test)")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                    help="lockstep (default: reproducible, as fast as the nodes answer) or realtime (10 Hz)")
    ap.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    ap.add_argument("--stochastic", action="store_true", help="sample actions instead of the mean")
    ap.add_argument("--timeout", type=float, default=0.0,
                    help="give up after this many wall-clock seconds (default: 120 + 3 x the time limit)")
    ap.add_argument("--start-timeout", type=float, default=120.0,
                    help="the simulator starts without robots that have not answered after this [s]; "
                         "also the longest wait for the recorder to match the policy nodes (0: no limit)")
    ap.add_argument("--lockstep-timeout", type=float, default=1.0,
                    help="lockstep: step without a missing command after this [s] (default 1)")
    ap.add_argument("--record", default=None, metavar="FILE",
                    help="MCAP bag of the run (default out/fleet_<timestamp>.mcap)")
    ap.add_argument("--no-record", action="store_true", help="do not record the run")
    ap.add_argument("--log-dir", default=None, help="where the nodes' logs go (default: a temporary directory)")
    add_scanner_arguments(ap, "each policy_node re-projects its scans to the model's laser origin "
                              "(scanner_x)")
    add_scan_error_arguments(ap)  # sim_node scan_noise / scan_dropout, policy_node fill_gaps
    ap.add_argument("--no-shield", action="store_true",
                    help="policy_node shield:=false: the policy's own commands, without the safety "
                         "shield (the paper; default: the shield, each robot with its footprint)")
    ap.add_argument("--no-recovery", action="store_true",
                    help="policy_node recovery:=false: no stall recovery (default: after "
                         "recovery_stall_time without progress a robot spins towards open space and "
                         "drives out; drl_maca.rl.recovery)")
    ap.add_argument("--json", action="store_true", help="also print the metrics as one JSON line")
    return ap


def child_env() -> dict:
    """Environment of the node processes (the ROS middleware settings of the project)."""
    env = dict(os.environ)
    from . import FASTDDS_TRANSPORTS

    env["FASTDDS_BUILTIN_TRANSPORTS"] = FASTDDS_TRANSPORTS
    env["RMW_IMPLEMENTATION"] = "rmw_fastrtps_cpp"
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env["PYTHONUNBUFFERED"] = "1"
    env["OMP_NUM_THREADS"] = env.get("OMP_NUM_THREADS", "1")
    from . import PARENT_ENV

    env[PARENT_ENV] = str(os.getpid())
    return env


def _scenario_info(spec: str, robots: Optional[int], seed: int):
    """(scenario, controlled indices) of the layout the simulator will draw first."""
    import numpy as np

    from drl_maca.sim.scenario_io import resolve_scenario

    gen = resolve_scenario(spec, robots)
    sc = gen(np.random.default_rng(seed))
    controlled = [i for i, r in enumerate(sc.robots) if not r.noncooperative]
    return sc, controlled


def model_laser_offset(model_dir: Optional[str]) -> Optional[float]:
    """A model's laser mount ahead of the robot centre [m] (``model.json`` ``laser.offset``), or
    None (no model, or a model that does not say): the simulator then keeps its default."""
    if not model_dir:
        return None
    try:
        off = json.loads((Path(model_dir) / "model.json").read_text())["laser"]["offset"]
        return None if off is None else float(off)
    except (OSError, ValueError, KeyError, TypeError):
        return None


def sim_command(args, num_robots: int, laser_offset: Optional[float] = None) -> list:
    cmd = [sys.executable, "-m", "drl_maca.ros.sim_node", "--ros-args",
           "-p", f"scenario:={args.scenario}", "-p", f"num_robots:={num_robots}",
           "-p", f"seed:={args.seed}", "-p", f"mode:={args.mode}",
           "-p", f"start_timeout:={float(args.start_timeout)}",
           "-p", f"lockstep_timeout:={float(args.lockstep_timeout)}", "-p", "episodes:=1"]
    if getattr(args, "record", None):  # the first step waits until the recorder reads every robot
        cmd += ["-p", "wait_for_readers:=1"]
    from drl_maca.eval.policies import scanner_from_args

    scanner = scanner_from_args(args)
    if scanner is not None:  # the robots carry their own scanner
        kw = scanner.sim_kwargs()
        cmd += ["-p", f"laser_offset:={kw['laser_offset']!r}", "-p", f"laser_fov:={kw['fov']!r}",
                "-p", f"laser_beams:={kw['num_beams']}"]
    elif laser_offset is not None:  # the robots' lasers where the model says its laser sits
        cmd += ["-p", f"laser_offset:={float(laser_offset)!r}"]
    for key in ("scan_noise", "scan_dropout"):  # the scanner's errors
        if getattr(args, key, 0.0):
            cmd += ["-p", f"{key}:={float(getattr(args, key))!r}"]
    return cmd


def wait_for_log(children: "Children", name: str, ready, timeout: float, stop=None) -> bool:
    """Wait until ``ready(log)`` holds for the whole log of ``name`` (False: a node died, a
    signal came or ``timeout`` s passed first)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if ready(children.text(name)):
            return True
        if children.dead() or (stop and stop.get("signal") is not None):
            return False
        time.sleep(0.05)
    return False


_MATCHED = re.compile(r"matched (\d+) publisher\(s\) on (\S+)")


def recorder_matches(log: str) -> dict:
    """``{topic: publishers}``: the largest matched-publisher count the recorder logged per topic
    (its ``matched <n> publisher(s) on <topic>`` lines)."""
    out: dict = {}
    for n, topic in _MATCHED.findall(log):
        out[topic] = max(out.get(topic, 0), int(n))
    return out


def recorder_command(args) -> list:
    return [sys.executable, "-m", "drl_maca.ros.recorder", "--ros-args", "-p", f"output:={args.record}"]


def footprint_params(robot) -> list:
    """policy_node ``-p`` arguments of a scenario robot's footprint for the shield: a disc's
    radius, or the bounding box of a rectangle or polygon around its centre."""
    from drl_maca.rl.shield import Footprint

    poly = robot.polygon()
    if poly is None:
        return ["-p", f"robot_radius:={float(robot.radius)!r}"]
    fp = Footprint.of_polygon(poly)
    return ["-p", "robot_radius:=0.0", "-p", f"robot_half_length:={fp.half_x!r}",
            "-p", f"robot_half_width:={fp.half_y!r}"]


def policy_command(args, i: int, model_dir: Optional[str], robot=None) -> list:
    """The policy_node command line of robot ``i`` (``robot``: its scenario RobotSpec, for the
    shield's footprint; None = the node's default disc)."""
    cmd = [sys.executable, "-m", "drl_maca.ros.policy_node", "--ros-args",
           "-r", f"__ns:=/robot_{i}", "-p", "use_sim_time:=true",
           "-p", f"controller:={args.controller}", "-p", f"seed:={args.seed + i}",
           "-p", f"deterministic:={'false' if args.stochastic else 'true'}"]
    if model_dir:
        cmd += ["-p", f"model:={model_dir}"]
    if getattr(args, "scanner_offset", None) is not None:  # re-project to the model's laser
        cmd += ["-p", f"scanner_x:={float(args.scanner_offset)!r}"]
    if getattr(args, "fill_gaps", 0):
        cmd += ["-p", f"fill_gaps:={int(args.fill_gaps)}"]
    if getattr(args, "no_shield", False):
        cmd += ["-p", "shield:=false"]
    elif robot is not None:
        cmd += footprint_params(robot)
    if getattr(args, "no_recovery", False):
        cmd += ["-p", "recovery:=false"]
    return cmd


class Children:
    """The node processes: start, watch, stop (SIGINT -> SIGTERM -> SIGKILL)."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.procs: dict = {}
        self._files: list = []

    def start(self, name: str, cmd: list, env: dict, log_path: Optional[Path] = None) -> subprocess.Popen:
        log_path = log_path or self.log_dir / f"{name}.log"
        self.log_paths = getattr(self, "log_paths", {})
        self.log_paths[name] = log_path
        log = open(log_path, "wb")
        self._files.append(log)
        # Own session: a Ctrl-C in the terminal reaches only this supervisor, which then stops
        # the nodes in order (policies first, so that their last zero command reaches the sim).
        proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
                                env=env, start_new_session=True)
        self.procs[name] = proc
        return proc

    def dead(self) -> dict:
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def stop(self, names=None) -> dict:
        names = list(self.procs) if names is None else names
        procs = {n: self.procs[n] for n in names if n in self.procs}
        for sig, grace in ((signal.SIGINT, STOP_GRACE[0]), (signal.SIGTERM, STOP_GRACE[1]), (signal.SIGKILL, 5.0)):
            alive = [p for p in procs.values() if p.poll() is None]
            if not alive:
                break
            for p in alive:
                try:
                    p.send_signal(sig)
                except ProcessLookupError:
                    pass
            deadline = time.monotonic() + grace
            while time.monotonic() < deadline and any(p.poll() is None for p in alive):
                time.sleep(0.05)
        return {n: p.poll() for n, p in procs.items()}

    def close(self):
        for f in self._files:
            f.close()

    def text(self, name: str) -> str:
        """The whole log of ``name`` ("" when it cannot be read)."""
        try:
            return getattr(self, "log_paths", {}).get(name, self.log_dir / f"{name}.log").read_text(errors="replace")
        except OSError:
            return ""

    def tail(self, name: str, lines: int = 15) -> str:
        return "\n".join(self.text(name).splitlines()[-lines:])


def compute_metrics(summary: dict) -> dict:
    """The paper's metrics of an ``episode_summary`` (policy-driven robots only)."""
    import numpy as np

    robots = [r for r in summary["robots"] if r.get("controlled", True)]
    outcome = np.array([r["outcome_code"] for r in robots])
    t = np.array([r["time_s"] for r in robots], dtype=float)
    length = np.array([r["path_length_m"] for r in robots], dtype=float)
    start = np.array([r["start"][:2] for r in robots], dtype=float)
    goal = np.array([r["goal"] for r in robots], dtype=float)
    v_max = float(summary.get("v_max", 1.0))
    arrival = float(summary.get("arrival_radius", 0.1))
    try:
        from drl_maca.eval.metrics import episode_metrics
    except ImportError:
        episode_metrics = None
    if episode_metrics is not None:
        return episode_metrics(outcome, t, length, start, goal, v_max=v_max, arrival_radius=arrival)
    ok = outcome == 1  # plain fallback, same definitions
    straight = np.maximum(np.hypot(*(goal - start).T) - arrival, 0.0)
    res = {"robots": len(robots), "arrived": int(ok.sum()), "success_rate": float(ok.mean()),
           "robot_collisions": int(np.sum(outcome == 2)), "obstacle_collisions": int(np.sum(outcome == 3)),
           "timeouts": int(np.sum((outcome == 4) | (outcome == 0)))}
    if ok.any():
        res["extra_time"] = float(t[ok].mean() - straight[ok].mean() / v_max)
        res["extra_distance"] = float(length[ok].mean() - straight[ok].mean())
        res["avg_speed"] = float(np.mean(length[ok] / t[ok]))
    else:
        res["extra_time"] = res["extra_distance"] = res["avg_speed"] = float("nan")
    return res


def format_metrics(summary: dict, m: dict) -> str:
    def f(x, unit):
        return "n/a (no robot arrived)" if not math.isfinite(x) else f"{x:.3f} {unit}"

    lines = [
        f"episode: scenario {summary['scenario']}, {m['robots']} policy-driven robots, "
        f"{summary['steps']} steps ({summary['sim_time_s']:.1f} s simulated, "
        f"{summary['wall_time_s']:.1f} s wall, mode {summary['mode']}; start-up "
        f"{summary.get('start_wait_s', float('nan')):.1f} s)",
        f"  success rate    {m['success_rate']:.3f}  ({m['arrived']} arrived, "
        f"{m['robot_collisions']} robot collisions, {m['obstacle_collisions']} obstacle collisions, "
        f"{m['timeouts']} timeouts)",
        f"  extra time      {f(m['extra_time'], 's')}",
        f"  extra distance  {f(m['extra_distance'], 'm')}",
        f"  average speed   {f(m['avg_speed'], 'm/s')}",
    ]
    timing = summary.get("timing")
    if summary.get("mode") == "realtime" and timing:
        lines.append(f"  real-time loop  {timing['missed_commands']} commands not renewed between steps, "
                     f"{timing['late_steps']} late steps, longest step interval "
                     f"{timing['max_step_interval_s'] * 1e3:.0f} ms")
    return "\n".join(lines)


def _say(msg: str) -> None:
    print(f"[fleet] {msg}", flush=True)


def main(argv: Optional[list] = None) -> int:
    args = build_parser().parse_args(argv)
    if args.robots is not None and args.robots < 1:
        print("drl-maca fleet: --robots must be >= 1", file=sys.stderr)
        return 2
    from drl_maca.eval.policies import scan_errors_from_args, scanner_from_args

    try:
        scanner_from_args(args)
        scan_errors_from_args(args)
    except ValueError as exc:
        print(f"drl-maca fleet: {exc}", file=sys.stderr)
        return 2
    if args.no_record:
        args.record = None
    elif not args.record:
        args.record = f"out/fleet_{time.strftime('%Y%m%d_%H%M%S')}.mcap"
    if args.record:
        import importlib.util

        if importlib.util.find_spec("drl_maca.ros.recorder") is None:
            _say(f"recording not available yet: --record {args.record} ignored")
            args.record = None
        else:
            args.record = str(Path(args.record).resolve())
    try:
        sc, controlled = _scenario_info(args.scenario, args.robots, args.seed)
    except (ValueError, OSError) as exc:
        print(f"drl-maca fleet: {exc}", file=sys.stderr)
        return 2
    model_dir = None
    if args.controller == "learned":
        from drl_maca.paths import default_model_dir

        model_dir = str(Path(args.model).resolve()) if args.model else str(default_model_dir())
        # the two files of drl_maca.rl.model_io's format (checked without importing torch here;
        # each policy node validates the model when it loads it)
        if not all((Path(model_dir) / f).is_file() for f in ("model.json", "model.safetensors")):
            print(f"drl-maca fleet: no model at {model_dir} (model.json + model.safetensors); train "
                  "one (drl-maca train), pass --model DIR, or use --controller straight",
                  file=sys.stderr)
            return 2
    timeout = args.timeout if args.timeout > 0 else 120.0 + 3.0 * sc.time_limit + args.start_timeout
    log_dir = Path(args.log_dir) if args.log_dir else Path(tempfile.mkdtemp(prefix="drl_maca_fleet_"))
    log_dir.mkdir(parents=True, exist_ok=True)

    stop = {"signal": None}

    def on_signal(signum, _frame):
        stop["signal"] = signum

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    children = Children(log_dir)
    env = child_env()
    summary = None
    status = 1
    rclpy_up = False
    try:
        _say(f"{sc.name}: {sc.num_robots} robots ({len(controlled)} policy-driven), mode {args.mode}, "
             f"controller {args.controller}" + (f" {model_dir}" if model_dir else "")
             + f", ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID', '0')}, logs in {log_dir}")
        # Order: recorder, policy nodes, simulator. A lockstep run goes as fast as the policies
        # answer and a volatile message sent before the recorder matched its publisher is not in
        # the bag: the simulator starts once the recorder has matched every policy node's
        # publishers, and (wait_for_readers) holds the first step until the recorder reads every
        # robot's scan and odometry.
        if args.record:
            Path(args.record).parent.mkdir(parents=True, exist_ok=True)
            children.start("recorder", recorder_command(args), env,
                           log_path=Path(args.record).with_suffix(".recorder.log"))
            wait_for_log(children, "recorder", lambda log: "recording to" in log, 15.0, stop)
        for i in controlled:
            children.start(f"policy_node_{i}", policy_command(args, i, model_dir, sc.robots[i]), env)
        if args.record and len(controlled):
            want = {f"/robot_{i}/cmd_vel": 1 for i in controlled}
            want["/diagnostics"] = len(controlled)
            limit = float(args.start_timeout) if args.start_timeout > 0 else math.inf  # 0: wait forever

            def matched(log):
                got = recorder_matches(log)
                return all(got.get(t, 0) >= n for t, n in want.items())

            if not wait_for_log(children, "recorder", matched, limit, stop):
                _say("warning: the recorder has not matched every policy node's publishers yet "
                     "(their first messages may be missing from the bag); starting anyway")
        children.start("sim_node", sim_command(args, sc.num_robots, model_laser_offset(model_dir)), env)
        # rclpy only after the fork/exec of every child.
        import rclpy
        import rclpy.executors
        from rclpy.signals import SignalHandlerOptions
        from std_msgs.msg import String

        from . import qos

        ctx = rclpy.Context()
        rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
        rclpy_up = True
        node = rclpy.create_node("fleet_monitor", context=ctx)
        got = []
        node.create_subscription(String, "/episode_summary", lambda m: got.append(m.data), qos.EPISODE)
        executor = rclpy.executors.SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        t0 = time.monotonic()
        reported = set()
        while True:
            executor.spin_once(timeout_sec=0.1)
            if got:
                summary = json.loads(got[-1])
                break
            if stop["signal"] is not None:
                _say(f"interrupted (signal {stop['signal']}); stopping the nodes")
                status = 130
                break
            dead = children.dead()
            if "sim_node" in dead:
                _say(f"sim_node exited with status {dead['sim_node']}:\n{children.tail('sim_node')}")
                break
            for name, rc in dead.items():
                if name not in reported:
                    reported.add(name)
                    what = "the run is not recorded" if name == "recorder" else "its robot gets zero commands"
                    _say(f"warning: {name} exited with status {rc} ({what}):\n{children.tail(name, 8)}")
            if time.monotonic() - t0 > timeout:
                _say(f"no episode result after {timeout:.0f} s; giving up (see {log_dir})")
                break
        executor.shutdown()
        node.destroy_node()
    finally:
        t_stop = time.monotonic()
        policies = [n for n in children.procs if n not in ("sim_node", "recorder")]
        codes = children.stop(policies)
        codes.update(children.stop(["sim_node"]))
        codes.update(children.stop(["recorder"]))  # last: it closes the bag (summary + index)
        _say(f"stopped {len(codes)} node processes in {time.monotonic() - t_stop:.1f} s")
        children.close()
        if rclpy_up:
            rclpy.try_shutdown(context=ctx)
        for s, h in previous.items():
            signal.signal(s, h)
    unclean = {n: c for n, c in codes.items() if c not in (0, -signal.SIGINT)}
    if unclean:
        _say(f"nodes that did not exit cleanly: {unclean}")
    if args.record and Path(args.record).is_file():
        _say(f"recorded the run to {args.record}")
        _say(f"replay it with: drl-maca replay {args.record} --out {Path(args.record).with_suffix('')}_replay [--gif]")
    if summary is None:
        return status
    m = compute_metrics(summary)
    print(format_metrics(summary, m), flush=True)
    if args.json:
        def finite(v):
            return v if not isinstance(v, float) or math.isfinite(v) else None

        print(json.dumps({"summary": summary, "metrics": {k: finite(v) for k, v in m.items()}}),
              flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
