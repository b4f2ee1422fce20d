"""scan -> cmd_vel latency of one policy_node process over DDS (a benchmark, not a test).

    python -m drl_maca.ros.bench [--model DIR] [--count 600] [--rate 20] [--json]

Starts ``python -m drl_maca.ros.policy_node`` in namespace ``/bench``, publishes a goal,
odometry and 512-beam scans at ``--rate`` Hz from this process, and measures, per scan, the
time from ``publish(scan)`` to the arrival of the node's ``cmd_vel`` answer (a full round trip
through the middleware: two DDS hops, resampling, the 3-frame stack, inference, publishing).
Without ``--model`` a random-initialised model in the real format is used (same network, so
the same inference cost). How many robots sim_node plus policy nodes hold at 10 Hz is measured
with ``drl-maca fleet --mode realtime --robots N`` (its "real-time loop" line).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

import numpy as np


def main(argv: Optional[list] = None) -> int:
    ap = argparse.ArgumentParser(prog="drl-maca bench ros", description=__doc__.split("\n")[0])
    ap.add_argument("--model", default=None, help="model directory (default: a random-initialised one)")
    ap.add_argument("--count", type=int, default=600, help="scans to time (default 600)")
    ap.add_argument("--rate", type=float, default=20.0, help="scan rate [Hz] (default 20)")
    ap.add_argument("--warmup", type=int, default=50, help="scans before timing starts (default 50)")
    ap.add_argument("--json", action="store_true", help="print one JSON line")
    args = ap.parse_args(argv)

    import rclpy
    import rclpy.executors
    from geometry_msgs.msg import PoseStamped, Twist
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import LaserScan

    from . import msgs, qos
    from .fleet import child_env

    tmp = tempfile.TemporaryDirectory(prefix="drl_maca_bench_")
    model = args.model
    if model is None:
        from drl_maca.rl.model_io import save_model
        from drl_maca.rl.network import PolicyNet, ValueNet
        from drl_maca.rl.normalizer import ObsNormalizer

        model = str(Path(tmp.name) / "model")
        save_model(model, PolicyNet(seed=0), ValueNet(seed=0), ObsNormalizer(), {"note": "benchmark"})
    log = open(Path(tmp.name) / "policy_node.log", "wb")
    proc = subprocess.Popen([sys.executable, "-m", "drl_maca.ros.policy_node", "--ros-args", "-r",
                             "__ns:=/bench", "-p", f"model:={model}"], stdout=log, stderr=subprocess.STDOUT,
                            env=child_env())
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("latency_bench", context=ctx)
    ex = rclpy.executors.SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    scan_pub = node.create_publisher(LaserScan, "/bench/scan", qos.SENSOR_PUB)
    odom_pub = node.create_publisher(Odometry, "/bench/odom", qos.SENSOR_PUB)
    goal_pub = node.create_publisher(PoseStamped, "/bench/goal_pose", qos.GOAL_LATCHED)
    spec = msgs.LaserSpec()
    scan = msgs.make_scan(spec, "base_scan", 0.1)
    rng = np.random.default_rng(0)
    odom = msgs.make_odom("odom", "base_link")
    state = {"t_pub": None, "lat": []}

    def on_cmd(_msg):
        if state["t_pub"] is not None:
            state["lat"].append(time.perf_counter() - state["t_pub"])
            state["t_pub"] = None

    node.create_subscription(Twist, "/bench/cmd_vel", on_cmd, qos.CMD)
    now = lambda: node.get_clock().now().nanoseconds * 1e-9  # noqa: E731
    goal_pub.publish(msgs.make_goal("odom", now(), 1e3, 1.0))
    period = 1.0 / args.rate
    sent = 0
    timed = []
    try:
        deadline = time.monotonic() + 120 + (args.count + args.warmup) * period * 3
        nxt = time.monotonic()
        while len(timed) < args.count and time.monotonic() < deadline:
            if time.monotonic() >= nxt:
                if sent == args.warmup:
                    state["lat"] = []
                t = now()
                msgs.fill_odom(odom, t, 0.0, 0.0, 0.0, 0.3, 0.0)
                odom_pub.publish(odom)
                scan.ranges = msgs.ranges_array(rng.uniform(0.5, 4.0, 512).astype(np.float32))
                msgs.sec_to_stamp(t, scan.header.stamp)
                state["t_pub"] = time.perf_counter()
                scan_pub.publish(scan)
                sent += 1
                nxt += period
                if sent > args.warmup:
                    timed = state["lat"]
            ex.spin_once(timeout_sec=max(0.0, min(0.01, nxt - time.monotonic())))
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
        proc.send_signal(2)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
    lat_ms = np.array(timed) * 1e3
    if len(lat_ms) == 0:
        print("no answers from policy_node; log:\n" + (Path(tmp.name) / "policy_node.log").read_text(),
              file=sys.stderr)
        return 1
    res = {"scans_timed": int(len(lat_ms)), "rate_hz": args.rate,
           "p50_ms": float(np.percentile(lat_ms, 50)), "p90_ms": float(np.percentile(lat_ms, 90)),
           "p99_ms": float(np.percentile(lat_ms, 99)), "max_ms": float(lat_ms.max()),
           "answered_fraction": float(len(lat_ms) / max(1, sent - args.warmup)),
           "cpus": os.cpu_count()}
    if args.json:
        print(json.dumps(res))
    else:
        print(f"scan -> cmd_vel round trip over {res['scans_timed']} scans at {args.rate:g} Hz: "
              f"p50 {res['p50_ms']:.2f} ms, p90 {res['p90_ms']:.2f} ms, p99 {res['p99_ms']:.2f} ms, "
              f"max {res['max_ms']:.2f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
