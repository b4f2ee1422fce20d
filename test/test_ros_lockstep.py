"""sim_node in lockstep mode: the world advances only when the commands arrived (or a time-out
passed), and reproduces the in-process simulator exactly. This test plays both robots' policy."""
import math
import time

import numpy as np
import pytest

from test_ros_support import Bus, NodeProcess

SEED = 3
TIMEOUT = 2.0  # lockstep_timeout [s]
CMDS = {0: (0.5, 0.2), 1: (0.3, -0.1)}


class Player:
    """Answers each scan of robot i with CMDS[i], while the scan's stamp is below a limit."""

    def __init__(self, bus: Bus):
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry
        from sensor_msgs.msg import LaserScan

        from drl_maca.ros import msgs, qos

        self.bus, self.msgs = bus, msgs
        node = bus.node
        self.limit = {0: -1.0, 1: -1.0}
        self.stamps = {0: [], 1: []}
        self.odom = {0: {}, 1: {}}
        self.goals = {}
        self.pubs = {i: node.create_publisher(Twist, f"/robot_{i}/cmd_vel", qos.CMD) for i in (0, 1)}
        for i in (0, 1):
            node.create_subscription(LaserScan, f"/robot_{i}/scan", lambda m, i=i: self._scan(i, m), qos.SENSOR_SUB)
            node.create_subscription(Odometry, f"/robot_{i}/odom", lambda m, i=i: self._odom(i, m), qos.SENSOR_SUB)
            node.create_subscription(PoseStamped, f"/robot_{i}/goal_pose",
                                     lambda m, i=i: self.goals.__setitem__(i, m), qos.GOAL_LATCHED)

    def _odom(self, i, m):
        o = self.msgs.odom_from_msg(m)
        self.odom[i][round(o.stamp, 6)] = o

    def _scan(self, i, m):
        t = self.msgs.stamp_to_sec(m.header.stamp)
        self.stamps[i].append((time.monotonic(), t))
        if t < self.limit[i] - 1e-6:
            self.pubs[i].publish(self.msgs.twist(*CMDS[i]))

    def latest(self, i=0):
        return max((t for _, t in self.stamps[i]), default=-1.0)


@pytest.fixture(scope="module")
def player(tmp_path_factory):
    log = tmp_path_factory.mktemp("lockstep") / "sim_node.log"
    node = NodeProcess("drl_maca.ros.sim_node",
                       ["-p", "scenario:=circle", "-p", "num_robots:=2", "-p", "mode:=lockstep",
                        "-p", f"seed:={SEED}", "-p", f"lockstep_timeout:={TIMEOUT}", "-p", "start_timeout:=0.0",
                        "-p", "lockstep_resend:=0.2"], log)
    bus = Bus("lockstep_test")
    p = Player(bus)
    p.node = node
    assert bus.spin_until(lambda: len(p.goals) == 2 and p.stamps[0] and p.stamps[1], 90), node.text()
    yield p
    bus.close()
    assert node.stop() == 0, node.text()


def reference_states(steps):
    """The in-process simulator with the same scenario, seed and commands."""
    from drl_maca.sim import MultiRobotSim
    from drl_maca.sim.scenario_io import resolve_scenario

    sim = MultiRobotSim([resolve_scenario("circle", 2)], seed=SEED, mode="eval")
    sim.reset()
    out = {0: (sim.state.pos.copy(), sim.state.theta.copy())}
    for k, acts in enumerate(steps, start=1):
        sim.step(np.array(acts, dtype=np.float64))
        out[k] = (sim.state.pos.copy(), sim.state.theta.copy())
    return out


def assert_pose(o, pos, theta):
    assert (o.x, o.y) == pytest.approx((pos[0], pos[1]), abs=1e-9)
    assert math.remainder(o.yaw - theta, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


def test_nothing_moves_without_commands(player):
    player.bus.spin(1.0)
    assert player.latest(0) == 0.0 and player.latest(1) == 0.0


def test_advances_one_step_per_round_of_commands_and_waits_otherwise(player):
    player.limit = {0: 0.3, 1: 0.3}  # answer the scans of steps 0, 1, 2
    assert player.bus.spin_until(lambda: player.latest(0) >= 0.3 - 1e-6 and player.latest(1) >= 0.3 - 1e-6, 30)
    player.bus.spin(1.0)  # < lockstep_timeout: no commands, no step
    assert player.latest(0) == pytest.approx(0.3) and player.latest(1) == pytest.approx(0.3)
    seen = sorted({round(t, 6) for _, t in player.stamps[0]})
    assert seen == [0.0, 0.1, 0.2, 0.3]


def test_reproduces_the_in_process_simulator_exactly(player):
    player.limit = {0: 0.5, 1: 0.5}
    assert player.bus.spin_until(lambda: 0.5 in player.odom[0] and 0.5 in player.odom[1], 30)
    ref = reference_states([[CMDS[0], CMDS[1]]] * 5)
    for k in range(6):
        for i in (0, 1):
            o = player.odom[i][round(0.1 * k, 6)]
            assert_pose(o, ref[k][0][i], ref[k][1][i])


def test_missing_command_waits_for_the_timeout_then_gives_zero(player):
    player.limit = {0: 0.8, 1: 0.5}  # robot 1 goes silent
    assert player.bus.spin_until(lambda: player.latest(0) >= 0.6 - 1e-6, 3 * TIMEOUT + 10)
    published = min(t for t, s in player.stamps[0] if abs(s - 0.5) < 1e-6)
    first = min(t for t, s in player.stamps[0] if s > 0.55)
    assert first - published >= 0.8 * TIMEOUT  # waited for robot 1
    # afterwards robot 1 is not waited for: the next steps come without time-outs
    assert player.bus.spin_until(lambda: player.latest(0) >= 0.8 - 1e-6 and 0.8 in player.odom[0]
                                 and 0.8 in player.odom[1], TIMEOUT + 5)
    t08 = min(t for t, s in player.stamps[0] if s > 0.75)
    assert t08 - first < TIMEOUT
    ref = reference_states([[CMDS[0], CMDS[1]]] * 5 + [[CMDS[0], (0.0, 0.0)]] * 3)
    for k in (6, 7, 8):
        for i in (0, 1):
            assert_pose(player.odom[i][round(0.1 * k, 6)], ref[k][0][i], ref[k][1][i])
    assert "no command from robots [1]" in player.node.text()
