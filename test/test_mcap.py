"""MCAP record / replay (drl_maca.ros.recorder, drl-maca replay): real DDS processes, no mocks.

A short ``drl-maca fleet`` run records a bag; the bag is read back by two independent readers
(``rosbags`` and ``mcap-ros2-support``), scored by ``drl-maca replay`` and compared with what the
fleet printed. Recorders stopped with SIGTERM leave a valid indexed file; one killed with SIGKILL
is repaired by ``drl-maca replay --recover``.
"""
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from test_ros_support import ROOT, NodeProcess, ros_env

FLEET_METRICS = ("success_rate", "extra_time", "extra_distance", "avg_speed")


def cli(*args, limit=150):
    return ["timeout", "-k", "5", str(limit), sys.executable, "-m", "drl_maca.cli", *args]


def run_fleet(tmp: Path, scenario: str, bag: Path) -> dict:
    res = subprocess.run(
        cli("fleet", "--scenario", scenario, "--robots", "3", "--controller", "straight", "--json",
            "--record", str(bag), "--log-dir", str(tmp / f"logs_{scenario}")),
        env=ros_env(), cwd=ROOT, capture_output=True, text=True, timeout=180)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out
    assert f"recorded the run to {bag}" in out and f"drl-maca replay {bag} --out" in out, out
    return {"out": out, "json": json.loads([ln for ln in res.stdout.splitlines() if ln.startswith("{")][-1])}


@pytest.fixture(scope="module")
def circle_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mcap_circle")
    bag = tmp / "circle.mcap"
    return bag, run_fleet(tmp, "circle", bag)


def mcap_summary(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def test_fleet_bag_is_rosbag2_mcap_readable_by_mcap_ros2_and_rosbags(circle_run):
    bag, run = circle_run
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    summary = mcap_summary(bag)
    assert summary is not None and summary.chunk_indexes and summary.statistics.message_count > 0
    with open(bag, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        counts, scan, first_stamp = {}, None, {}
        for schema, channel, message, msg in reader.iter_decoded_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            assert "offered_qos_profiles" in channel.metadata
            assert message.log_time > 1_000_000_000 * 10**9  # ns since the epoch
            assert message.publish_time > 1_000_000_000 * 10**9
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/robot_0/scan" and scan is None:
                scan = msg
            if channel.topic.endswith("/scan"):
                first_stamp.setdefault(channel.topic, msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec)
    steps = {r["robot"]: r["steps"] for r in run["json"]["summary"]["robots"]}
    for i in range(3):
        assert counts[f"/robot_{i}/scan"] > 0 and counts[f"/robot_{i}/odom"] > 0
        assert counts[f"/robot_{i}/episode"] == 1 and counts[f"/robot_{i}/goal_pose"] >= 1
        # the whole run, also when it lasts a fraction of a second (lockstep): the first
        # observation (sim time 0) and a command for every step the robot drove
        assert first_stamp[f"/robot_{i}/scan"] == 0.0
        assert steps[i] > 0 and counts[f"/robot_{i}/cmd_vel"] >= steps[i], (i, steps, counts)
    assert counts["/episode_summary"] == 1
    assert counts["/diagnostics"] >= 3  # the policy nodes' status (at their first command, then 1 Hz)
    assert len(scan.ranges) == 512
    assert summary.statistics.message_count == sum(counts.values())

    # the independent reader (rosbags: its own MCAP parser, CDR decoder and QoS YAML parser)
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as r:
        conns = {c.topic: c for c in r.connections}
        assert conns["/robot_0/scan"].msgtype == "sensor_msgs/msg/LaserScan"
        assert conns["/robot_0/odom"].msgtype == "nav_msgs/msg/Odometry"
        qos = conns["/robot_0/episode"].ext.offered_qos_profiles
        assert qos and qos[0].durability.value == 1  # transient local, as sim_node offers it
        assert conns["/robot_0/scan"].msgcount == counts["/robot_0/scan"]
        n = 0
        for c, _t, raw in r.messages(connections=[conns["/robot_1/scan"]]):
            m = r.deserialize(raw, c.msgtype)
            assert len(m.ranges) == 512 and m.header.frame_id == "robot_1/base_scan"
            n += 1
        assert n == counts["/robot_1/scan"]
        assert conns["/diagnostics"].msgtype == "diagnostic_msgs/msg/DiagnosticArray"
        dq = conns["/diagnostics"].ext.offered_qos_profiles
        assert dq and all(q.durability.value == 1 for q in dq)  # transient local: late readers get it
        ids = set()
        for c, _t, raw in r.messages(connections=[conns["/diagnostics"]]):
            for st in r.deserialize(raw, c.msgtype).status:
                ids.add(st.hardware_id)
                assert st.name.endswith("/policy_node: collision avoidance")
                assert {kv.key for kv in st.values} >= {"state", "goal_distance", "no_progress_s"}
        assert ids == {"/robot_0", "/robot_1", "/robot_2"}


def _replay(bag: Path, out: Path, *extra) -> dict:
    res = subprocess.run(cli("replay", str(bag), "--out", str(out), *extra, limit=120), cwd=ROOT,
                         env=ros_env(), capture_output=True, text=True, timeout=150)
    assert res.returncode == 0, res.stdout + res.stderr
    return json.loads((out / "metrics.json").read_text())["metrics"]


def _same(a, b):
    if a is None or (isinstance(a, float) and math.isnan(a)):
        return b is None or (isinstance(b, float) and math.isnan(b))
    return b is not None and abs(a - b) <= 1e-3


def test_replay_recomputes_the_fleets_metrics_and_draws(circle_run, tmp_path):
    bag, run = circle_run
    m = _replay(bag, tmp_path / "rep", "--gif")
    want = run["json"]["metrics"]
    for k in FLEET_METRICS + ("robots", "arrived", "robot_collisions", "timeouts"):
        assert _same(m[k], want[k]), (k, m[k], want[k])
    # path lengths rebuilt from the odometry = the simulator's own
    sim = [r["path_length_m"] for r in run["json"]["summary"]["robots"]]
    assert m["path_length_odom_m"] == pytest.approx(sim, abs=1e-6)
    for name in ("trajectories.png", "trajectories.gif"):
        data = (tmp_path / "rep" / name).read_bytes()
        assert len(data) > 1000
    assert (tmp_path / "rep" / "trajectories.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (tmp_path / "rep" / "trajectories.gif").read_bytes()[:6] == b"GIF89a"


def test_replay_metrics_of_a_successful_run(tmp_path):
    """random_open with the straight controller: every robot arrives -> finite time / distance."""
    bag = tmp_path / "open.mcap"
    run = run_fleet(tmp_path, "random_open", bag)
    want = run["json"]["metrics"]
    assert want["arrived"] > 0
    m = _replay(bag, tmp_path / "rep")
    for k in FLEET_METRICS:
        assert math.isfinite(want[k]) and m[k] == pytest.approx(want[k], abs=1e-3), (k, m[k], want[k])
    assert (tmp_path / "rep" / "trajectories.png").stat().st_size > 1000


def test_recorder_sigterm_leaves_valid_file_and_sigkill_is_recoverable(tmp_path):
    from mcap.reader import make_reader
    from mcap.stream_reader import StreamReader
    from mcap.records import Message

    sim = NodeProcess("drl_maca.ros.sim_node",
                      ["-p", "scenario:=circle", "-p", "num_robots:=2", "-p", "mode:=realtime",
                       "-p", "wait_for_robots:=false", "-p", "episodes:=0", "-p", "rate_hz:=20.0"],
                      tmp_path / "sim.log", limit=120)
    recs = {name: NodeProcess("drl_maca.ros.recorder",
                              ["-r", f"__node:=rec_{name}", "-p", f"output:={tmp_path / name}.mcap",
                               "-p", "chunk_period:=0.5"], tmp_path / f"{name}.log", limit=120)
            for name in ("term", "kill")}
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # until both have written a few chunks
            files = [tmp_path / f"{n}.mcap" for n in recs]
            if all(f.exists() and f.stat().st_size > 50_000 for f in files):
                break
            time.sleep(0.3)
        recs["kill"].kill()  # SIGKILL: no summary, no index
        recs["term"].signal(signal.SIGTERM)
        assert recs["term"].proc.wait(30) == 0, recs["term"].text()
    finally:
        for r in recs.values():
            if r.alive():
                r.kill()
        sim.stop()

    # SIGTERM: valid, indexed, every message reachable through the index
    summary = mcap_summary(tmp_path / "term.mcap")
    assert summary is not None and len(summary.chunk_indexes) >= 2
    with open(tmp_path / "term.mcap", "rb") as f:
        n = sum(1 for _ in make_reader(f).iter_messages(topics=["/robot_0/odom"]))
    assert n > 0 and n == summary.statistics.channel_message_counts[
        next(c.id for c in summary.channels.values() if c.topic == "/robot_0/odom")]

    # SIGKILL: the file has no summary section; --recover rewrites what the complete chunks hold
    killed = tmp_path / "kill.mcap"
    with open(killed, "rb") as f:
        try:
            assert make_reader(f).get_summary() is None
        except Exception:  # noqa: BLE001 -- a truncated file may also just fail to parse
            pass
    res = subprocess.run(cli("replay", "--recover", str(killed), "--out", str(tmp_path / "fixed.mcap"), limit=60),
                         cwd=ROOT, env=ros_env(), capture_output=True, text=True, timeout=90)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "recovered" in res.stdout
    fixed = mcap_summary(tmp_path / "fixed.mcap")
    assert fixed is not None and fixed.chunk_indexes and fixed.statistics.message_count > 0
    # the same messages as a plain sequential read of the killed file's complete records
    raw = 0
    with open(killed, "rb") as f:
        try:
            for rec in StreamReader(f).records:
                raw += isinstance(rec, Message)
        except Exception:  # noqa: BLE001 -- the truncated tail
            pass
    assert fixed.statistics.message_count == raw
    # a prefix of the recording: each topic's sequence numbers are 0..k-1
    with open(tmp_path / "fixed.mcap", "rb") as f:
        seqs = {}
        for _s, ch, msg in make_reader(f).iter_messages(log_time_order=False):
            seqs.setdefault(ch.topic, []).append(msg.sequence)
    assert "/robot_0/scan" in seqs
    for topic, s in seqs.items():
        assert sorted(s) == list(range(len(s))), topic
