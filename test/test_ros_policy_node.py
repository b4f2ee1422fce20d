"""policy_node as a separate process over real DDS, driven by this test's own rclpy node."""
import math
import signal
import time

import numpy as np
import pytest

from test_ros_support import Bus, NodeProcess, make_test_model

NS = "/r0"
BOUND_V, BOUND_W = 1.0, 1.0


class Rig:
    """Publishes scan / odom / goal_pose into NS and collects cmd_vel."""

    def __init__(self, bus: Bus, ns: str = NS):
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import LaserScan

        from drl_maca.ros import msgs, qos

        self.bus, self.msgs = bus, msgs
        n = bus.node
        self.scan_pub = n.create_publisher(LaserScan, f"{ns}/scan", qos.SENSOR_PUB)
        self.odom_pub = n.create_publisher(Odometry, f"{ns}/odom", qos.SENSOR_PUB)
        self.goal_pub = n.create_publisher(PoseStamped, f"{ns}/goal_pose", qos.GOAL_LATCHED)
        self.goal_pub_volatile = n.create_publisher(PoseStamped, f"{ns}/goal_pose", qos.GOAL_VOLATILE)
        self.cmds = []
        n.create_subscription(Twist, f"{ns}/cmd_vel",
                              lambda m: self.cmds.append((time.monotonic(), m.linear.x, m.angular.z)), qos.CMD)
        self.spec = msgs.LaserSpec()
        self.scan = msgs.make_scan(self.spec, "base_scan", 0.1)
        self.set_ranges(np.full(512, 2.5, dtype=np.float32))
        self.odom = msgs.make_odom("odom", "base_link")
        self.pose = (0.0, 0.0, 0.0, 0.2, 0.1)  # x, y, yaw, v, w
        self.send_odom = True
        self.last_scan_mono = None

    def set_ranges(self, r, angle_min=None, inc=None):
        m = self.scan
        m.angle_min = self.spec.angle_min if angle_min is None else angle_min
        m.angle_increment = self.spec.angle_increment if inc is None else inc
        m.angle_max = m.angle_min + m.angle_increment * (len(r) - 1)
        m.ranges = self.msgs.ranges_array(r)

    def send(self):
        now = self.bus.now()
        if self.send_odom:
            self.msgs.fill_odom(self.odom, now, *self.pose)
            self.odom_pub.publish(self.odom)
        self.msgs.sec_to_stamp(now, self.scan.header.stamp)
        self.scan_pub.publish(self.scan)
        self.last_scan_mono = time.monotonic()

    def goal(self, x, y, frame="odom", volatile=False):
        (self.goal_pub_volatile if volatile else self.goal_pub).publish(
            self.msgs.make_goal(frame, self.bus.now(), x, y))
        self.bus.spin(0.3)

    def drive(self, seconds, every=None):
        """Send scans + odometry at 10 Hz for ``seconds``; returns the commands received."""
        t0 = time.monotonic()
        self.bus.spin(seconds, every or self.send)
        return [c for c in self.cmds if c[0] >= t0]


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    return make_test_model(tmp_path_factory.mktemp("model") / "m")


@pytest.fixture(scope="module")
def rig(model_dir, tmp_path_factory):
    log = tmp_path_factory.mktemp("logs") / "policy_node.log"
    node = NodeProcess("drl_maca.ros.policy_node",
                       ["-r", f"__ns:={NS}", "-p", f"model:={model_dir}", "-p", "executor:=events"], log)
    bus = Bus("policy_test")
    r = Rig(bus)
    r.node, r.model_dir = node, model_dir
    ok = bus.spin_until(lambda: r.cmds, 90, every=r.send)
    assert ok, f"policy_node never answered a scan:\n{node.text()}"
    yield r
    bus.close()
    node.stop()


@pytest.fixture(scope="module")
def reference(model_dir):
    from drl_maca.rl.policy import LearnedPolicy

    return LearnedPolicy(model_dir, threads=1)


def expected(reference, scan_ranges, gx, gy, pose):
    """What the node must command for a steady scan (3 identical frames)."""
    from drl_maca.ros.msgs import goal_polar

    x, y, yaw, v, w = pose
    d, a = goal_polar(gx, gy, x, y, yaw)
    stack = np.repeat(np.asarray(scan_ranges, np.float32)[None, None], 3, axis=1)
    vel = np.array([[min(max(v, 0), BOUND_V), min(max(w, -BOUND_W), BOUND_W)]], np.float32)
    return reference.act(stack, np.array([[d, a]], np.float32), vel)[0]


def side_node(rig, tmp_path, ns, params, ranges, pose, goal, seconds=0.8, angle_min=None, inc=None):
    """A second policy_node in ``ns`` with ``-p`` ``params``, fed ``ranges`` (at ``angle_min`` /
    ``inc``) and ``pose``, then ``goal``: (its Rig, the commands of the last ``seconds``, its log)."""
    args = ["-r", f"__ns:={ns}", "-p", f"model:={rig.model_dir}"]
    for p in params:
        args += ["-p", p]
    node = NodeProcess("drl_maca.ros.policy_node", args, tmp_path / f"{ns.strip('/')}.log")
    side = Rig(rig.bus, ns=ns)
    side.set_ranges(ranges, angle_min=angle_min, inc=inc)
    side.pose = pose
    try:
        assert rig.bus.spin_until(lambda: side.cmds, 90, every=side.send), f"no answer:\n{node.text()}"
        side.goal(*goal)
        cmds = side.drive(seconds)
        text = node.text()
    finally:
        node.stop()
    return side, cmds, text


def wall_ahead(distance):
    """Model-laser ranges of a wall ``distance`` m ahead of the laser (4 m: no return)."""
    from drl_maca.ros.msgs import LaserSpec

    c = np.cos(LaserSpec().angles())
    return np.where(c > distance / 4.0, distance / np.maximum(c, 1e-9), 4.0).astype(np.float32)


def in_bounds(cmds):
    return all(math.isfinite(v) and math.isfinite(w) and 0.0 <= v <= BOUND_V and -BOUND_W <= w <= BOUND_W
               for _, v, w in cmds)


def test_zero_velocity_without_goal(rig):
    cmds = rig.drive(1.0)
    assert len(cmds) >= 3
    assert all((v, w) == (0.0, 0.0) for _, v, w in cmds)


def test_drives_with_goal_and_command_equals_the_policy(rig, reference):
    rig.pose = (0.0, 0.0, 0.0, 0.2, 0.1)
    rig.goal(3.0, 1.0)
    cmds = rig.drive(1.0)
    assert len(cmds) >= 3 and in_bounds(cmds)
    want = expected(reference, np.full(512, 2.5), 3.0, 1.0, rig.pose)
    _, v, w = cmds[-1]
    assert v > 0.1
    assert (v, w) == pytest.approx((float(want[0]), float(want[1])), abs=1e-5)


def test_goal_in_base_frame_is_transformed_into_odom(rig, reference):
    rig.pose = (1.0, 1.0, math.pi / 2, 0.0, 0.0)
    rig.drive(0.3)
    rig.goal(2.0, 0.0, frame="base_link", volatile=True)  # 2 m ahead = (1, 3) in odom
    cmds = rig.drive(0.8)
    want = expected(reference, np.full(512, 2.5), 1.0, 3.0, rig.pose)
    assert cmds[-1][1:] == pytest.approx((float(want[0]), float(want[1])), abs=1e-5)


def test_goal_in_unknown_frame_is_refused(rig):
    rig.pose = (0.0, 0.0, 0.0, 0.0, 0.0)
    rig.goal(3.0, 0.0)
    assert rig.drive(0.6)[-1][1] > 0
    rig.goal(3.0, 0.0, frame="map")
    cmds = rig.drive(0.8)
    assert cmds[-1][1:] == (0.0, 0.0)
    assert "goal in frame 'map' refused" in rig.node.text()


def test_goal_reached_stops(rig):
    rig.pose = (0.0, 0.0, 0.0, 0.0, 0.0)
    rig.goal(3.0, 0.0)
    assert rig.drive(0.6)[-1][1] > 0
    rig.goal(0.05, 0.0)  # within the 0.1 m tolerance
    cmds = rig.drive(0.8)
    assert cmds and all((v, w) == (0.0, 0.0) for _, v, w in cmds[2:])
    assert "reached" in rig.node.text()


def test_stops_within_half_a_second_when_scans_stop(rig):
    rig.goal(4.0, 1.0)
    assert rig.drive(0.8)[-1][1] > 0
    last_scan = rig.last_scan_mono
    rig.bus.spin(1.0, lambda: rig.odom_pub.publish(rig.msgs.fill_odom(rig.odom, rig.bus.now(), *rig.pose)))
    zeros = [c for c in rig.cmds if c[0] > last_scan and (c[1], c[2]) == (0.0, 0.0)]
    assert zeros, "no zero command after the scans stopped"
    assert zeros[0][0] - last_scan <= 0.5


def test_stops_when_odometry_stops(rig):
    rig.goal(4.0, 2.0)
    assert rig.drive(0.8)[-1][1] > 0
    rig.send_odom = False
    try:
        cmds = rig.drive(1.0)
    finally:
        rig.send_odom = True
    assert cmds[-1][1:] == (0.0, 0.0)


MALFORMED = {
    "all NaN": dict(r=np.full(512, np.nan)),
    "wrong length": dict(r=np.full(100, 2.0), angle_max=math.pi / 2),
    "empty": dict(r=np.zeros(0), angle_max=math.pi / 2),
    "zero increment": dict(r=np.full(512, 2.0), inc=0.0, angle_max=-math.pi / 2),
    "negative range_max": dict(r=np.full(512, 2.0), range_max=-1.0),
    "stale stamp": dict(r=np.full(512, 2.0), age=30.0),
    "NaN angle": dict(r=np.full(512, 2.0), angle_min=float("nan")),
}


def _malformed_scan(rig, r, angle_min=-math.pi / 2, inc=math.pi / 511, angle_max=None, range_max=4.0, age=0.0):
    from sensor_msgs.msg import LaserScan

    m = LaserScan()
    m.header.frame_id = "base_scan"
    rig.msgs.sec_to_stamp(max(rig.bus.now() - age, 0.0), m.header.stamp)
    m.angle_min, m.angle_increment = float(angle_min), float(inc)
    m.angle_max = float(angle_min + inc * (len(r) - 1)) if angle_max is None else float(angle_max)
    m.range_min, m.range_max = 0.0, float(range_max)
    m.ranges = rig.msgs.ranges_array(np.asarray(r, np.float32))
    return m


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_scan_gives_zero_and_node_survives(rig, case):
    rig.goal(4.0, -1.0)
    assert rig.drive(0.5)[-1][1] > 0
    bad = _malformed_scan(rig, **MALFORMED[case])

    def send_bad():
        rig.msgs.fill_odom(rig.odom, rig.bus.now(), *rig.pose)
        rig.odom_pub.publish(rig.odom)
        rig.msgs.sec_to_stamp(max(rig.bus.now() - MALFORMED[case].get("age", 0.0), 0.0), bad.header.stamp)
        rig.scan_pub.publish(bad)

    cmds = rig.drive(0.6, send_bad)
    assert cmds and cmds[-1][1:] == (0.0, 0.0)
    assert rig.node.alive()
    assert rig.drive(0.5)[-1][1] > 0  # a good scan drives again


def test_all_inf_scan_is_free_space_per_rep117(rig, reference):
    rig.pose = (0.0, 0.0, 0.0, 0.0, 0.0)
    rig.goal(3.0, 0.5)
    rig.set_ranges(np.full(512, np.inf, dtype=np.float32))
    try:
        cmds = rig.drive(0.8)
    finally:
        rig.set_ranges(np.full(512, 2.5, dtype=np.float32))
    want = expected(reference, np.full(512, 4.0), 3.0, 0.5, rig.pose)
    assert cmds[-1][1:] == pytest.approx((float(want[0]), float(want[1])), abs=1e-5)


def test_360_beam_270_degree_scanner_is_resampled(rig, reference):
    from drl_maca.ros.msgs import LaserSpec, ScanResampler, scan_to_model

    r = np.full(360, 3.0, dtype=np.float32)
    r[170:200] = 0.6  # something just left of ahead
    rig.pose = (0.0, 0.0, 0.0, 0.3, 0.0)
    rig.goal(3.0, 0.2)
    rig.set_ranges(r, angle_min=math.radians(-135), inc=math.radians(0.75))
    try:
        cmds = rig.drive(0.8)
        model_input = scan_to_model(rig.scan, ScanResampler(LaserSpec()))
    finally:
        rig.set_ranges(np.full(512, 2.5, dtype=np.float32))
    assert model_input.shape == (512,) and model_input.min() == np.float32(0.6)
    want = expected(reference, model_input, 3.0, 0.2, rig.pose)
    assert cmds[-1][1:] == pytest.approx((float(want[0]), float(want[1])), abs=1e-5)


def test_a_scanner_mounted_elsewhere_is_reprojected_by_the_node(rig, reference, tmp_path):
    """scanner_x / scanner_y / scanner_yaw: a 270 deg scanner 0.2 m ahead, 5 cm right, turned
    0.4 rad left; the node's command is the policy's on the scan re-projected to the model's
    laser (drl_maca.sim.scan_reproject), not on the scan as it came."""
    from drl_maca.ros.msgs import LaserSpec, ScanResampler, scan_to_model
    from drl_maca.sim.scan_reproject import ScannerMount

    r = np.full(360, 3.0, dtype=np.float32)
    r[150:200] = 0.7  # something ahead-left of the scanner
    r1, cmds, text = side_node(rig, tmp_path, "/r1", ["scanner_x:=0.2", "scanner_y:=-0.05", "scanner_yaw:=0.4"],
                               r, (0.0, 0.0, 0.0, 0.3, 0.0), (3.0, -0.5),
                               angle_min=math.radians(-135), inc=math.radians(0.75))
    assert "scans re-projected" in text
    moved = scan_to_model(r1.scan, ScanResampler(LaserSpec(), mount=ScannerMount(0.2, -0.05, 0.4)))
    as_is = scan_to_model(r1.scan, ScanResampler(LaserSpec()))
    assert np.abs(moved - as_is).max() > 0.5
    want = expected(reference, moved, 3.0, -0.5, r1.pose)
    assert cmds and cmds[-1][1:] == pytest.approx((float(want[0]), float(want[1])), abs=1e-5)


def test_fill_gaps_closes_missing_returns_in_a_surface_before_the_policy(rig, reference, tmp_path):
    """fill_gaps:=3: a wall 1.5 m ahead whose scan misses returns (+inf and NaN, 1-3 beams
    wide) reaches the policy closed, as drl_maca.sim.scan_gaps fills it; a 20-beam opening
    stays open."""
    from drl_maca.ros.msgs import LaserSpec, ScanResampler, scan_to_model
    from drl_maca.sim.scan_gaps import fill_scan_gaps

    spec = LaserSpec()
    wall = (1.5 / np.maximum(np.cos(spec.angles()), 0.3)).astype(np.float32)  # a wall ahead
    r = wall.copy()
    r[100] = np.inf
    r[200:202] = np.nan
    r[300:303] = np.inf
    r[400:420] = np.inf  # an opening, not a gap
    r2, cmds, text = side_node(rig, tmp_path, "/r2", ["fill_gaps:=3"], r, (0.0, 0.0, 0.0, 0.3, 0.0), (3.0, 0.5))
    assert "gaps of up to 3 beams filled" in text
    as_is = scan_to_model(r2.scan, ScanResampler(spec))
    filled = fill_scan_gaps(as_is, spec.angle_min, spec.angle_increment, spec.range_max, 3)
    assert np.all(as_is[[100, 200, 201, 300, 301, 302]] == 4.0)
    holes = [100, 200, 201, 300, 301, 302]
    assert filled[holes] == pytest.approx(wall[holes], abs=1e-3)  # where the wall is
    assert np.all(filled[400:420] == 4.0)
    want = expected(reference, filled, 3.0, 0.5, r2.pose)
    assert cmds and cmds[-1][1:] == pytest.approx((float(want[0]), float(want[1])), abs=1e-5)


def test_fuzz_thousands_of_malformed_messages(rig):
    """NaN/inf/negative ranges, empty arrays, wrong beam counts, zero/negative increments, stale
    and future stamps, wrong frames, huge values; bad odometry and goals in between."""
    rng = np.random.default_rng(0)
    rig.pose = (0.0, 0.0, 0.0, 0.0, 0.0)
    rig.goal(4.0, 0.0)
    start = time.monotonic()
    specials = np.array([np.nan, np.inf, -np.inf, -1.0, 0.0, 1e30, -1e30, 1e-30], np.float32)
    for k in range(2000):
        kind = k % 10
        n = int(rng.choice([0, 1, 2, 100, 511, 512, 513, 2048]))
        r = rng.uniform(-5, 50, n).astype(np.float32)
        if n:
            mask = rng.random(n) < 0.3
            r[mask] = rng.choice(specials, size=int(mask.sum()))
        amin = float(rng.choice([-math.pi / 2, -math.pi, 0.0, math.pi, 1e6, -7.0]))
        inc = float(rng.choice([math.pi / 511, -math.pi / 511, 0.0, 1e-9, 0.5, -2.0, math.radians(0.75)]))
        m = _malformed_scan(rig, r if n else np.zeros(0), angle_min=amin, inc=inc,
                            range_max=float(rng.choice([4.0, 30.0, 0.0, -1.0, 1e30])),
                            age=float(rng.choice([0.0, 0.0, 10.0, -5.0, 1e6])))
        m.header.frame_id = str(rng.choice(["base_scan", "", "weird frame/with spaces", "x" * 300]))
        m.range_min = float(rng.choice([0.0, 0.1, -1.0, 5.0]))
        if rng.random() < 0.1:
            m.angle_max = float(rng.choice([0.0, -1e9, 1e9]))
        rig.scan_pub.publish(m)
        if kind == 3:
            od = rig.msgs.fill_odom(rig.msgs.make_odom(str(rng.choice(["odom", "other"])), "base_link"),
                                    rig.bus.now(), 0.0, 0.0, 0.0, 0.0, 0.0)
            v = [float(x) for x in rng.choice([np.nan, np.inf, 1e12, 0.5], size=5)]
            od.pose.pose.position.x, od.pose.pose.position.y = v[0], v[1]
            od.twist.twist.linear.x, od.twist.twist.angular.z = v[2], v[3]
            od.pose.pose.orientation.z = v[4]
            od.pose.pose.orientation.w = float(rng.choice([0.0, 1.0, np.nan]))
            rig.odom_pub.publish(od)
        if kind == 7:
            g = rig.msgs.make_goal(str(rng.choice(["odom", "map", ""])), rig.bus.now(),
                                   float(rng.choice([np.nan, 1e9, 2.0])), float(rng.choice([np.inf, -3.0])))
            rig.goal_pub_volatile.publish(g)
        if k % 20 == 0:
            rig.bus.executor.spin_once(timeout_sec=0.005)
    rig.bus.spin(0.5)
    fuzz_cmds = [c for c in rig.cmds if c[0] >= start]
    assert len(fuzz_cmds) > 50
    assert in_bounds(fuzz_cmds)
    assert rig.node.alive()
    rig.goal(4.0, 0.5)
    cmds = rig.drive(1.0)
    assert in_bounds(cmds) and cmds[-1][1] > 0, "does not drive again after the fuzzing"


def shielded(v, w, ranges, footprint=None):
    """What the node's shield makes of the policy's (v, w) on the newest scan ``ranges``."""
    from drl_maca.rl.shield import Footprint, shield_actions
    from drl_maca.ros.msgs import LaserSpec

    spec = LaserSpec()
    out, info = shield_actions(np.asarray(ranges, np.float64)[None], np.array([[v, w]]), spec.angles(),
                               laser_offset=spec.offset, range_max=spec.range_max,
                               footprint=footprint or Footprint(radius=0.12), dt=0.1, w_max=BOUND_W)
    return out[0], info


def test_the_shield_slows_and_turns_the_policy_near_a_wall(rig, reference):
    """shield (default true): with a wall 0.12 m ahead of the laser the command is the policy's
    action through drl_maca.rl.shield (slowed, turned away), not the policy's own; far from
    everything (the other tests: 2.5 m) the shield leaves it alone."""
    assert "safety shield on" in rig.node.text()
    wall = wall_ahead(0.12)
    rig.set_ranges(wall)
    rig.pose = (0.0, 0.0, 0.0, 0.4, 0.0)
    try:
        rig.goal(3.0, 0.2)
        cmds = rig.drive(1.0)
    finally:
        rig.set_ranges(np.full(512, 2.5, dtype=np.float32))
    raw = expected(reference, wall, 3.0, 0.2, rig.pose)
    want, info = shielded(float(raw[0]), float(raw[1]), wall)
    assert info["slowed"][0], "the test wall must be near enough for the shield to act"
    assert cmds and cmds[-1][1:] == pytest.approx((float(want[0]), float(want[1])), abs=1e-5)
    assert cmds[-1][1] < float(raw[0])
    free, info = shielded(1.0, 0.3, np.full(512, 2.5))
    assert tuple(free) == (1.0, 0.3) and not info["slowed"][0]


def refused_at_start(rig, args, log, text):
    """A policy_node started with ``args`` exits with an error status at start-up and its log
    says ``text``."""
    bad = NodeProcess("drl_maca.ros.policy_node", args, log)
    try:
        rig.bus.spin_until(lambda: not bad.alive(), 60)
        assert not bad.alive() and bad.proc.returncode != 0
        assert text in bad.text(), bad.text()
    finally:
        bad.stop()


def test_shield_off_publishes_the_policy_and_bad_footprints_are_refused(rig, model_dir, reference, tmp_path):
    """shield:=false: the policy's own command at the same wall (and no stall recovery, whose
    drive out goes through the shield); a negative robot_radius stops the node at start-up with
    a message that names it."""
    wall = wall_ahead(0.12)
    r3, cmds, text = side_node(rig, tmp_path, "/r3", ["shield:=false"], wall, (0.0, 0.0, 0.0, 0.4, 0.0), (3.0, 0.2))
    assert "safety shield off" in text
    assert "stall recovery off (it drives out through the shield)" in text
    want = expected(reference, wall, 3.0, 0.2, r3.pose)
    assert cmds and cmds[-1][1:] == pytest.approx((float(want[0]), float(want[1])), abs=1e-5)
    refused_at_start(rig, ["-r", "__ns:=/r4", "-p", f"model:={model_dir}", "-p", "robot_radius:=-0.1"],
                     tmp_path / "r4.log", "Footprint.radius")


def pocket_ahead():
    """Model-laser ranges of a pocket: 0.3 m within 0.4 rad ahead, 0.25 m on the left (a robot
    beside), nothing on the right within 3 m."""
    from drl_maca.ros.msgs import LaserSpec

    a = LaserSpec().angles()
    return np.where(np.abs(a) <= 0.4, 0.3, np.where(a > 0, 0.25, 3.0)).astype(np.float32)


def test_stall_recovery_spins_to_open_space_drives_out_and_can_be_off(rig, model_dir, tmp_path):
    """recovery (the default) with recovery_stall_time 1 s: the odometry stands still in a pocket,
    so 1 s after the goal the robot spins in place towards the open right at recovery_spin_rate
    (through the shield: a spin in place is never cut); once the way ahead is open it drives out
    straight at recovery_drive_speed; a pause of the scans (the node stops the robot) restarts
    the stall clock; recovery:=false keeps the policy's commands; a bad setting stops the node at
    start-up with a message that names it."""
    ns = "/rec"
    args = ["-r", f"__ns:={ns}", "-p", f"model:={model_dir}", "-p", "recovery_stall_time:=1.0",
            "-p", "recovery_spin_rate:=0.8", "-p", "recovery_drive_speed:=0.25"]
    node = NodeProcess("drl_maca.ros.policy_node", args, tmp_path / "rec.log")
    side = Rig(rig.bus, ns=ns)
    side.set_ranges(pocket_ahead())
    side.pose = (0.0, 0.0, 0.0, 0.0, 0.0)
    try:
        assert rig.bus.spin_until(lambda: side.cmds, 90, every=side.send), f"no answer:\n{node.text()}"
        side.goal(5.0, 0.0)
        t0 = time.monotonic()
        cmds = side.drive(2.5)
        early = [c for c in cmds if c[0] < t0 + 0.6]
        late = [c for c in cmds if c[0] > t0 + 1.8]
        assert early and all((v, w) != (0.0, -0.8) for _, v, w in early)  # the policy first
        assert late and all((v, w) == (0.0, -0.8) for _, v, w in late), late
        side.set_ranges(np.full(512, 2.5, dtype=np.float32))  # turned to open space
        t1 = time.monotonic()
        cmds = side.drive(1.0)
        out = [c for c in cmds if c[0] > t1 + 0.3]
        assert out and all((v, w) == (0.25, 0.0) for _, v, w in out), out
        # scans stop for 0.8 s (> scan_timeout: the node stops the robot), then come again: the
        # recovery starts over (the policy's commands, no drive out) instead of going on
        rig.bus.spin(0.8, lambda: side.odom_pub.publish(side.msgs.fill_odom(side.odom, rig.bus.now(), *side.pose)))
        t2 = time.monotonic()
        cmds = side.drive(0.6)
        again = [c for c in cmds if c[0] > t2 + 0.2]
        assert again and all((v, w) not in ((0.25, 0.0), (0.0, 0.0)) for _, v, w in again), again
        text = node.text()
        assert "stall recovery on (after 1 s without progress)" in text
    finally:
        node.stop()
    assert "1 stall recoveries" in node.text()
    off, cmds, text = side_node(rig, tmp_path, "/rec_off", ["recovery:=false", "recovery_stall_time:=0.5"],
                                pocket_ahead(), (0.0, 0.0, 0.0, 0.0, 0.0), (5.0, 0.0), seconds=2.0)
    assert "stall recovery off" in text
    assert cmds and all((v, w) != (0.0, -1.0) and (v, w) != (0.3, 0.0) for _, v, w in cmds)
    refused_at_start(rig, ["-r", "__ns:=/rec_bad", "-p", f"model:={model_dir}", "-p", "recovery_drive_time:=0.0"],
                     tmp_path / "rec_bad.log", "RecoveryConfig.drive_time")


def test_diagnostics_report_driving_stalled_stale_and_arrived(rig, tmp_path):
    """/diagnostics: OK while driving, WARN once the goal distance has not fallen by
    stall_distance for stall_timeout (the rig's odometry stands still), OK again after progress,
    ERROR while scans are missing, OK at the goal; the robot keeps driving while stalled."""
    from diagnostic_msgs.msg import DiagnosticArray

    ns = "/diag"
    args = ["-r", f"__ns:={ns}", "-p", f"model:={rig.model_dir}", "-p", "diagnostics_period:=0.1",
            "-p", "stall_timeout:=1.5", "-p", "stall_distance:=0.2"]
    node = NodeProcess("drl_maca.ros.policy_node", args, tmp_path / "diag.log")
    side = Rig(rig.bus, ns=ns)
    seen = []  # (monotonic time, level, message, values) of this node's statuses
    names = set()

    def on_diag(msg):
        for st in msg.status:
            if st.hardware_id == ns:
                seen.append((time.monotonic(), st.level[0], st.message, {kv.key: kv.value for kv in st.values}))
                names.add(st.name)

    from drl_maca.ros import qos

    sub = rig.bus.node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos.DIAGNOSTICS)
    try:
        assert rig.bus.spin_until(lambda: side.cmds and seen, 90, every=side.send), f"no answer:\n{node.text()}"
        assert seen[-1][1] == 0 and seen[-1][2] == "no goal" and seen[-1][3]["goal_x"] == ""
        assert names == {"/diag/policy_node: collision avoidance"}
        side.pose = (0.0, 0.0, 0.0, 0.0, 0.0)
        side.goal(20.0, 0.0)
        t0 = time.monotonic()
        cmds = side.drive(0.8)
        assert cmds[-1][1] > 0  # driving
        early = [d for d in seen if d[0] > t0 + 0.5]
        assert early and early[-1][1] == 0 and early[-1][2] == "driving"
        assert float(early[-1][3]["goal_distance"]) == pytest.approx(20.0, abs=1e-3)
        cmds = side.drive(1.5)  # the odometry stands still: no progress for > 1.5 s
        last = seen[-1]
        assert last[1] == 1 and last[2].startswith("stalled: no progress towards the goal for")
        assert last[3]["state"] == "stalled" and float(last[3]["no_progress_s"]) >= 1.5
        assert cmds[-1][1] > 0  # a report, not a rule: the policy still drives
        side.pose = (0.5, 0.0, 0.0, 0.0, 0.0)  # progress
        t1 = time.monotonic()
        side.drive(0.6)
        after = [d for d in seen if d[0] > t1 + 0.3]
        assert after and all(d[1] == 0 and d[2] == "driving" for d in after)
        t2 = time.monotonic()
        rig.bus.spin(1.0, lambda: side.odom_pub.publish(side.msgs.fill_odom(side.odom, rig.bus.now(), *side.pose)))
        missing = [d for d in seen if d[0] > t2 + 0.6]
        assert missing and missing[-1][1] == 2 and missing[-1][2].startswith("stopped: scan")
        side.pose = (19.95, 0.0, 0.0, 0.0, 0.0)
        t3 = time.monotonic()
        side.drive(0.8)
        done = [d for d in seen if d[0] > t3 + 0.5]
        assert done and done[-1][1] == 0 and done[-1][2] == "goal reached"
        assert int(done[-1][3]["commands"]) >= 20 and done[-1][3]["shield"] == "on"
    finally:
        rig.bus.node.destroy_subscription(sub)
        node.stop()
    refused_at_start(rig, ["-r", "__ns:=/diag_bad", "-p", f"model:={rig.model_dir}", "-p", "stall_timeout:=-1.0"],
                     tmp_path / "bad.log", "stall_timeout must be a number >= 0")


def test_diagnostics_on_state_change_and_latched_for_late_readers(rig, tmp_path):
    """A state change (no goal -> driving -> goal reached) is reported at once, not at the next
    period (here 100 s, never reached); a reader that subscribes later still gets the latest
    status (transient local), so a short fleet run's bag holds every robot's status."""
    from diagnostic_msgs.msg import DiagnosticArray

    from drl_maca.ros import qos

    ns = "/diag_now"
    args = ["-r", f"__ns:={ns}", "-p", f"model:={rig.model_dir}", "-p", "diagnostics_period:=100.0"]
    node = NodeProcess("drl_maca.ros.policy_node", args, tmp_path / "diag_now.log")
    side = Rig(rig.bus, ns=ns)
    early, late = [], []

    def keep(into):
        return lambda msg: into.extend(st.message for st in msg.status if st.hardware_id == ns)

    subs = [rig.bus.node.create_subscription(DiagnosticArray, "/diagnostics", keep(early), qos.DIAGNOSTICS)]
    try:
        assert rig.bus.spin_until(lambda: side.cmds, 90, every=side.send), f"no answer:\n{node.text()}"
        assert early == []  # "no goal" from the start: no change, no status before the period
        side.pose = (0.0, 0.0, 0.0, 0.0, 0.0)
        side.goal(20.0, 0.0)
        side.drive(0.8)
        assert early == ["driving"]  # once, at the first command towards the goal
        subs.append(rig.bus.node.create_subscription(DiagnosticArray, "/diagnostics", keep(late), qos.DIAGNOSTICS))
        assert rig.bus.spin_until(lambda: late, 10), "a late reader got no stored status"
        assert late == ["driving"]
        side.pose = (19.95, 0.0, 0.0, 0.0, 0.0)
        side.drive(0.8)
        assert early == ["driving", "goal reached"] and late == ["driving", "goal reached"]
    finally:
        for sub in subs:
            rig.bus.node.destroy_subscription(sub)
        node.stop()


def test_shutdown_publishes_zero_and_exits_cleanly(rig):
    rig.goal(4.0, -0.5)
    assert rig.drive(0.6)[-1][1] > 0
    t = time.monotonic()
    rig.node.signal(signal.SIGTERM)
    rig.bus.spin_until(lambda: not rig.node.alive(), 10)
    rig.bus.spin(0.5)
    assert rig.node.proc.wait(5) == 0, rig.node.text()
    after = [c for c in rig.cmds if c[0] >= t]
    assert after and after[-1][1:] == (0.0, 0.0)
    assert "stopped:" in rig.node.text()
