"""drl_maca.ros.msgs without a ROS graph: REP 117, scan resampling (hand-computed), geometry,
message round trips; plus the static checks of the launch file and the executables."""
import ast
import math
import py_compile
from pathlib import Path

import numpy as np
import pytest

from drl_maca.ros import msgs
from drl_maca.ros.msgs import LaserSpec, ScanError, ScanResampler, clean_ranges

ROOT = Path(__file__).resolve().parent.parent
D = math.radians


# ---------------------------------------------------------------------------- REP 117
def test_rep117_cleaning_table():
    r = [np.inf, -np.inf, np.nan, -1.0, 5.0, 40.0, 0.05, 2.0, 0.1, 30.0]
    out = clean_ranges(r, range_min=0.1, range_max=30.0, out_max=4.0)
    #       +inf  -inf  NaN     neg     5>4   >max  <min    ok   =min  =max
    want = [4.0, 0.0, np.nan, np.nan, 4.0, 4.0, np.nan, 2.0, 0.1, 4.0]
    np.testing.assert_array_equal(out, want)


def test_sim_ranges_become_inf_and_back():
    sim = np.array([4.0, 1.5, 3.9999, 4.0], dtype=np.float32)
    rep = msgs.rep117_ranges(sim, 4.0)
    assert np.isinf(rep[0]) and np.isinf(rep[3]) and rep[1] == np.float32(1.5)
    back = clean_ranges(rep, 0.0, 4.0, 4.0)
    np.testing.assert_allclose(back, [4.0, 1.5, 3.9999, 4.0], rtol=1e-6)


# ---------------------------------------------------------------------------- resampling
SMALL = LaserSpec(num_beams=3, fov=math.pi / 2, range_max=4.0)  # beams at -45, 0, 45 deg


def test_finer_scanner_takes_min_of_overlapping_cells():
    # 5 source beams at -45, -22.5, 0, 22.5, 45 deg (cells +-11.25); model cells +-22.5:
    # beam -45 <- sources 0, 1; beam 0 <- 1, 2, 3; beam 45 <- 3, 4 (touching cells excluded).
    rs = ScanResampler(SMALL)
    out, used, bad = rs.resample(np.array([1.0, 2.0, 3.0, 2.5, 1.5]), D(-45), D(22.5))
    np.testing.assert_array_equal(out, [1.0, 2.0, 1.5])
    assert (used, bad) == (5, 0)
    out, _, _ = rs.resample(np.array([3.0, 3.0, 0.7, 3.0, 3.0]), D(-45), D(22.5))
    np.testing.assert_array_equal(out, np.float32([3.0, 0.7, 3.0]))


def test_reversed_angle_order_gives_the_same_result():
    rs = ScanResampler(SMALL)
    r = np.array([1.0, 2.0, 3.0, 2.5, 1.5])
    out, _, _ = rs.resample(r[::-1].copy(), D(45), D(-22.5))
    np.testing.assert_array_equal(out, [1.0, 2.0, 1.5])


def test_narrow_coarse_scanner_leaves_unseen_beams_at_max_range():
    # 2 beams at -10 and +10 deg (cells +-10) reach only the middle model beam.
    rs = ScanResampler(SMALL)
    out, used, _ = rs.resample(np.array([3.0, 2.0]), D(-10), D(20))
    np.testing.assert_array_equal(out, [4.0, 2.0, 4.0])
    assert used == 2


def test_full_turn_scanner_wraps_angles():
    # 8 beams 0, 45, ..., 315 deg: 315 deg is -45 deg.
    rs = ScanResampler(SMALL)
    r = 0.4 * np.arange(1, 9)
    out, used, _ = rs.resample(r, 0.0, D(45))
    np.testing.assert_allclose(out, [3.2, 0.4, 0.8])
    assert used == 3


def test_invalid_readings_are_left_out_of_the_min():
    rs = ScanResampler(SMALL)
    out, used, bad = rs.resample(np.array([np.nan, 2.0, np.nan, np.nan, np.nan]), D(-45), D(22.5))
    np.testing.assert_array_equal(out, [2.0, 2.0, 4.0])  # the last cell saw only invalid values
    assert (used, bad) == (5, 4)


def test_simulator_geometry_maps_each_beam_onto_itself():
    spec = LaserSpec()
    rs = ScanResampler(spec)
    # LaserScan angles are float32: the identity must survive that rounding.
    a0, inc = float(np.float32(-math.pi / 2)), float(np.float32(math.pi / 511))
    idx, used = rs.index_map(512, a0, inc)
    assert idx.shape == (512, 1) and np.array_equal(idx[:, 0], np.arange(512)) and used.all()


def _scan(ranges, angle_min, inc, range_min=0.0, range_max=4.0, angle_max=None):
    from sensor_msgs.msg import LaserScan

    m = LaserScan()
    m.angle_min = float(angle_min)
    m.angle_increment = float(inc)
    m.angle_max = float(angle_min + inc * (len(ranges) - 1) if angle_max is None else angle_max)
    m.range_min, m.range_max = float(range_min), float(range_max)
    m.ranges = msgs.ranges_array(np.asarray(ranges, dtype=np.float32))
    return m


def test_360_beams_over_270_degrees_onto_512_over_180():
    spec = LaserSpec()
    rs = ScanResampler(spec)
    inc = D(0.75)
    r = np.full(360, 10.0, dtype=np.float32)  # scanner range 30 m: everything far is 4 m
    r[180] = 1.0                               # source beam 180 is at -135 + 135 = 0 deg
    out = msgs.scan_to_model(_scan(r, D(-135), inc, 0.05, 30.0), rs)
    a = spec.angles()
    # model beams whose cell (+-pi/1022) overlaps the source cell [-0.375, 0.375] deg read 1 m
    near = np.abs(a) < D(0.375) + math.pi / 1022 - 1e-3 * (math.pi / 511)
    assert near.sum() >= 2
    np.testing.assert_array_equal(out[near], 1.0)
    np.testing.assert_array_equal(out[~near], 4.0)


def test_a_scanner_mounted_elsewhere_is_reprojected_to_the_models_origin():
    from drl_maca.sim.scan_reproject import ScannerMount, ScanReprojector

    spec = LaserSpec()
    assert ScanResampler(spec, mount=ScannerMount(x=spec.offset)).reprojector is None  # the model's own mount
    mount = ScannerMount(x=0.15, y=-0.02, yaw=0.3)
    rs = ScanResampler(spec, mount=mount)
    r = np.full(360, 10.0, dtype=np.float32)  # a 270 deg scanner, 30 m range
    r[100:140] = 1.5
    r[5:20] = np.nan
    out = msgs.scan_to_model(_scan(r, D(-135), D(0.75), 0.05, 30.0), rs)
    want = ScanReprojector(512, math.pi, 4.0, spec.offset, mount)(clean_ranges(r, 0.05, 30.0, 4.0), D(-135), D(0.75))
    np.testing.assert_array_equal(out, want)
    assert 1.3 < out.min() < 1.7 and out.max() == 4.0
    # the invalid share counts the readings whose direction is in the model's view: turned by
    # 0.3 rad (17.19 deg), those are the source beams at -107.2 .. +72.8 deg, indices 37 .. 277
    bad_outside = np.full(360, 2.0, dtype=np.float32)
    bad_outside[:37] = np.nan
    bad_outside[278:] = np.nan  # 119 invalid, all out of view: accepted
    msgs.scan_to_model(_scan(bad_outside, D(-135), D(0.75), 0.05, 30.0), rs)
    bad_inside = np.full(360, 2.0, dtype=np.float32)
    bad_inside[37:167] = np.nan  # 130 of the 241 in view
    with pytest.raises(ScanError, match="130 of the 241"):
        msgs.scan_to_model(_scan(bad_inside, D(-135), D(0.75), 0.05, 30.0), rs)


def test_scan_geometry_errors():
    rs = ScanResampler(LaserSpec())
    ok = _scan(np.ones(512), -math.pi / 2, math.pi / 511)
    assert msgs.scan_to_model(ok, rs).shape == (512,)
    bad = {
        "empty": _scan([], -1.0, 0.01, angle_max=-1.0),
        "zero increment": _scan(np.ones(10), 0.0, 0.0, angle_max=0.0),
        "wrong length": _scan(np.ones(100), -math.pi / 2, math.pi / 511, angle_max=math.pi / 2),
        "non-finite angle": _scan(np.ones(10), float("nan"), 0.1),
        "range limits": _scan(np.ones(512), -math.pi / 2, math.pi / 511, range_min=5.0, range_max=4.0),
        "more than a turn": _scan(np.ones(1000), -math.pi, 0.01),
        "behind the robot": _scan(np.ones(10), D(150), D(5)),
        "all NaN": _scan(np.full(512, np.nan), -math.pi / 2, math.pi / 511),
    }
    for name, m in bad.items():
        with pytest.raises(ScanError):
            msgs.scan_to_model(m, rs)
            pytest.fail(f"{name} was accepted")


# ---------------------------------------------------------------------------- geometry
def test_quaternion_yaw_round_trip_and_invalid():
    for yaw in (0.0, 0.3, -2.0, math.pi - 1e-9):
        q = msgs.quaternion_from_yaw(yaw)
        assert msgs.yaw_from_quaternion(q.x, q.y, q.z, q.w) == pytest.approx(yaw, abs=1e-9)
    assert msgs.yaw_from_quaternion(0, 0, 0, 0) is None
    assert msgs.yaw_from_quaternion(float("nan"), 0, 0, 1) is None
    # not normalised: same heading
    assert msgs.yaw_from_quaternion(0, 0, 2 * math.sin(0.25), 2 * math.cos(0.25)) == pytest.approx(0.5)


def test_goal_polar_hand_computed():
    d, a = msgs.goal_polar(3.0, 4.0, 0.0, 0.0, 0.0)
    assert (d, a) == pytest.approx((5.0, math.atan2(4, 3)))
    d, a = msgs.goal_polar(0.0, 1.0, 0.0, 0.0, math.pi / 2)  # straight ahead
    assert (d, a) == pytest.approx((1.0, 0.0), abs=1e-12)
    d, a = msgs.goal_polar(-1.0, 0.0, 0.0, 0.0, 0.0)       # behind: -pi
    assert d == 1.0 and abs(a) == pytest.approx(math.pi)


def test_base_frame_goal_to_odom():
    od = msgs.Odom("odom", "base_link", 1.0, 2.0, math.pi / 2, 0.0, 0.0, 0.0)
    x, y = msgs.base_to_odom(2.0, 0.5, od)  # 2 m ahead, 0.5 m left of a robot facing +y
    assert (x, y) == pytest.approx((0.5, 4.0))


def test_odometry_and_goal_messages():
    od = msgs.fill_odom(msgs.make_odom("robot_1/odom", "robot_1/base_link"), 12.5, 1.0, -2.0, 0.7, 0.4, -0.2)
    o = msgs.odom_from_msg(od)
    assert (o.frame_id, o.child_frame_id) == ("robot_1/odom", "robot_1/base_link")
    assert (o.x, o.y, o.yaw, o.v, o.w, o.stamp) == pytest.approx((1.0, -2.0, 0.7, 0.4, -0.2, 12.5))
    od.pose.pose.position.x = float("nan")
    with pytest.raises(ValueError):
        msgs.odom_from_msg(od)
    g = msgs.make_goal("map", 3.0, 1.5, 2.5)
    assert msgs.goal_from_msg(g) == ("map", 1.5, 2.5, 3.0)
    g.pose.position.y = 1e9
    with pytest.raises(ValueError):
        msgs.goal_from_msg(g)


def test_stamp_conversion_and_twist():
    s = msgs.sec_to_stamp(3.25)
    assert (s.sec, s.nanosec) == (3, 250_000_000) and msgs.stamp_to_sec(s) == 3.25
    t = msgs.twist(0.5, -0.25)
    assert msgs.twist_to_vw(t) == (0.5, -0.25)
    t.linear.x = float("inf")
    assert msgs.twist_to_vw(t) == (0.0, -0.25)


def test_laser_spec_from_model_description():
    s = LaserSpec.from_model({"beams": 512, "fov_rad": math.pi, "range_max": 4.0, "offset": 0.08})
    assert s == LaserSpec(offset=0.08) and s.offset == 0.08
    assert s.angle_increment == pytest.approx(math.pi / 511)
    assert LaserSpec.from_model(None) == LaserSpec()
    with pytest.raises(ValueError):
        LaserSpec(num_beams=1)


# ---------------------------------------------------------------------------- packaging
def test_launch_file_is_valid_python_naming_both_executables():
    path = ROOT / "launch" / "fleet.launch.py"
    py_compile.compile(str(path), doraise=True)
    tree = ast.parse(path.read_text())
    names = {n.name for n in tree.body if isinstance(n, ast.FunctionDef)}
    assert "generate_launch_description" in names
    strings = {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}
    assert {"sim_node", "policy_node", "drl_maca"} <= strings
    # the simulator parameters it sets are sim_node's own
    sim_src = (ROOT / "drl_maca" / "ros" / "sim_node.py").read_text()
    for key in ("laser_offset", "laser_fov", "laser_beams", "scan_noise", "scan_dropout"):
        assert key in strings and f'declare(self, "{key}"' in sim_src, key


def test_node_executables_are_declared_for_lib_drl_maca():
    """``ros2 run drl_maca policy_node`` looks for <prefix>/lib/drl_maca/policy_node: the console
    scripts exist in setup.py and setup.cfg installs scripts there."""
    import importlib

    text = (ROOT / "setup.py").read_text()
    tree = ast.parse(text)
    scripts = None
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "CONSOLE_SCRIPTS" for t in node.targets):
            scripts = ast.literal_eval(node.value)
    assert scripts is not None
    entries = dict(s.replace(" ", "").split("=") for s in scripts)
    for exe, target in (("policy_node", "drl_maca.ros.policy_node:main"), ("sim_node", "drl_maca.ros.sim_node:main")):
        assert entries.get(exe) == target
        mod, func = target.split(":")
        assert callable(getattr(importlib.import_module(mod), func))
    assert "$base/lib/drl_maca" in (ROOT / "setup.cfg").read_text()
