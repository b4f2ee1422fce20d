"""sim_node in real-time mode as a separate process over real DDS (2 robots of the circle)."""
import math
import time

import numpy as np
import pytest

from test_ros_support import Bus, NodeProcess


class Listener:
    def __init__(self, bus: Bus, n: int = 2):
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry
        from rosgraph_msgs.msg import Clock
        from sensor_msgs.msg import LaserScan
        from std_msgs.msg import Float32MultiArray
        from visualization_msgs.msg import MarkerArray

        from drl_maca.ros import msgs, qos

        self.bus, self.msgs = bus, msgs
        node = bus.node
        self.scans = {i: [] for i in range(n)}
        self.odom = {i: [] for i in range(n)}
        self.info = {i: [] for i in range(n)}
        self.clock, self.markers = [], []
        for i in range(n):
            node.create_subscription(LaserScan, f"/robot_{i}/scan",
                                     lambda m, i=i: self.scans[i].append((time.monotonic(), m)), qos.SENSOR_SUB)
            node.create_subscription(Odometry, f"/robot_{i}/odom",
                                     lambda m, i=i: self.odom[i].append(m), qos.SENSOR_SUB)
            node.create_subscription(Float32MultiArray, f"/robot_{i}/step_info",
                                     lambda m, i=i: self.info[i].append(list(m.data)), qos.STEP_INFO)
        node.create_subscription(Clock, "/clock", lambda m: self.clock.append(msgs.stamp_to_sec(m.clock)),
                                 qos.SENSOR_SUB)
        node.create_subscription(MarkerArray, "/markers", lambda m: self.markers.append(m), qos.MARKERS)
        self.cmd_pub = node.create_publisher(Twist, "/robot_0/cmd_vel", qos.CMD)
        self.PoseStamped, self.qos = PoseStamped, qos

    def pose(self, i):
        o = self.msgs.odom_from_msg(self.odom[i][-1])
        return o


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    logs = tmp_path_factory.mktemp("sim_logs")
    node = NodeProcess("drl_maca.ros.sim_node",
                       ["-p", "scenario:=circle", "-p", "num_robots:=2", "-p", "mode:=realtime",
                        "-p", "wait_for_robots:=false", "-p", "episodes:=0", "-p", "seed:=1",
                        "-p", "laser_offset:=0.05", "-p", "scan_noise:=0.01",
                        "-p", "scan_dropout:=0.02"],
                       logs / "sim_node.log")
    bus = Bus("sim_test")
    lis = Listener(bus)
    lis.node, lis.logs = node, logs
    assert bus.spin_until(lambda: len(lis.scans[0]) >= 3 and lis.odom[1], 90), node.text()
    yield lis
    bus.close()
    assert node.alive(), node.text()
    assert node.stop() == 0, node.text()


def test_scans_have_512_beams_and_come_every_step(sim):
    t0 = time.monotonic()
    sim.bus.spin(2.0)
    got = [(t, m) for t, m in sim.scans[0] if t >= t0]
    # 10 Hz wall clock: loose bounds (a shared machine); the stamps are exact simulated time.
    assert 8 <= len(got) <= 40
    for _, m in got:
        assert len(m.ranges) == 512 and m.header.frame_id == "robot_0/base_scan"
        assert m.angle_min == pytest.approx(-math.pi / 2) and m.angle_max == pytest.approx(math.pi / 2)
        assert m.angle_increment == pytest.approx(math.pi / 511) and m.range_max == pytest.approx(4.0)
        r = np.asarray(m.ranges)
        assert np.all(np.isinf(r) | ((r >= 0) & (r < 4.0)))  # REP 117: no hit is +inf
    stamps = np.array([sim.msgs.stamp_to_sec(m.header.stamp) for _, m in got])
    steps = np.round(np.diff(stamps) / 0.1)
    assert np.all(steps >= 1) and np.allclose(np.diff(stamps), 0.1 * steps, atol=1e-6)
    assert sim.clock and max(sim.clock) == pytest.approx(stamps.max(), abs=0.25)


def test_odometry_frames_and_start_pose(sim):
    o = sim.pose(0)
    m = sim.odom[0][-1]
    assert (m.header.frame_id, m.child_frame_id) == ("robot_0/odom", "robot_0/base_link")
    # circle of 2: robot 0 starts at (4, 0) facing its antipode (heading pi), small jitter
    assert (o.x, o.y) == pytest.approx((4.0, 0.0), abs=0.1)
    assert abs(abs(o.yaw) - math.pi) < 0.1 and (o.v, o.w) == (0.0, 0.0)


def test_laser_offset_parameter_places_the_simulated_laser(sim):
    """``-p laser_offset:=0.05`` reaches the simulator: sim_info (latched) reports it."""
    import json

    from std_msgs.msg import String

    got = []
    sub = sim.bus.node.create_subscription(String, "/sim_info", lambda m: got.append(json.loads(m.data)),
                                           sim.qos.EPISODE)
    try:
        assert sim.bus.spin_until(lambda: got, 10)
    finally:
        sim.bus.node.destroy_subscription(sub)
    assert got[-1]["laser"]["offset"] == pytest.approx(0.05)
    # and -p scan_noise / scan_dropout (the scanner's errors; SimConfig validates them)
    assert (got[-1]["laser"]["scan_noise"], got[-1]["laser"]["scan_dropout"]) == \
        pytest.approx((0.01, 0.02))


def test_goal_pose_is_latched_for_late_subscribers(sim):
    got = []
    sub = sim.bus.node.create_subscription(sim.PoseStamped, "/robot_1/goal_pose", got.append, sim.qos.GOAL_LATCHED)
    try:
        assert sim.bus.spin_until(lambda: got, 10)
    finally:
        sim.bus.node.destroy_subscription(sub)
    g = got[-1]
    assert g.header.frame_id == "robot_1/odom"
    assert (g.pose.position.x, g.pose.position.y) == pytest.approx((4.0, 0.0), abs=1e-9)


def test_markers_show_obstacles_robots_goals(sim):
    assert sim.bus.spin_until(lambda: sim.markers, 5)
    ns = {(m.ns, m.id) for m in sim.markers[-1].markers}
    assert {("robots", 0), ("robots", 1), ("goals", 0), ("goals", 1)} <= ns
    assert all(m.header.frame_id == "map" for m in sim.markers[-1].markers)


def test_obeys_cmd_vel_and_stops_without_commands(sim):
    from drl_maca.ros.msgs import twist

    before0, before1 = sim.pose(0), sim.pose(1)
    sim.bus.spin(1.5, lambda: sim.cmd_pub.publish(twist(0.5, 0.0)))
    after0, after1 = sim.pose(0), sim.pose(1)
    # robot 0 drove forward along its heading (about -x); robot 1 got nothing and stayed
    moved = math.hypot(after0.x - before0.x, after0.y - before0.y)
    assert 0.3 < moved < 1.2
    assert (after0.x - before0.x) * math.cos(before0.yaw) > 0
    assert after0.v == pytest.approx(0.5) and after0.w == 0.0
    assert (after1.x, after1.y) == (before1.x, before1.y)
    # step_info of robot 0: progress towards the goal is rewarded
    infos = [d for d in sim.info[0] if d[8] == 0]
    assert infos and len(infos[-1]) == 9 and infos[-1][3] > 0
    # no more commands: once the last is older than cmd_timeout (0.3 s) the robot stops by itself
    # (waited for, not timed: a loaded machine can hold the 10 Hz loop back for a while)
    last = sim.pose(0).stamp
    assert sim.bus.spin_until(lambda: sim.pose(0).v == 0.0, 15.0), sim.pose(0)
    assert sim.pose(0).stamp > last


def test_killing_a_policy_node_does_not_stop_the_sim_and_a_restart_resumes(sim):
    args = ["-r", "__ns:=/robot_1", "-p", "use_sim_time:=true", "-p", "controller:=straight"]
    pol = NodeProcess("drl_maca.ros.policy_node", args, sim.logs / "policy_1.log")
    try:
        assert sim.bus.spin_until(lambda: sim.pose(1).v > 0.3, 60), pol.text()
        pol.kill()  # SIGKILL: no goodbye zero command
        # waited for, not timed (a loaded machine can hold the 10 Hz loop back for a while)
        assert sim.bus.spin_until(lambda: sim.pose(1).v == 0.0, 15.0), \
            "a robot without commands must stop (cmd_timeout)"
        p1 = sim.pose(1)
        assert sim.node.alive()
        n_scans = len(sim.scans[0])
        assert sim.bus.spin_until(lambda: len(sim.scans[0]) > n_scans, 10.0), "sim_node stopped publishing"
        pol = NodeProcess("drl_maca.ros.policy_node", args, sim.logs / "policy_1b.log")
        assert sim.bus.spin_until(lambda: sim.pose(1).v > 0.3, 60), pol.text()
        p2 = sim.pose(1)
        assert math.hypot(p2.x - p1.x, p2.y - p1.y) > 0.05
    finally:
        pol.stop()
