"""``drl-maca fleet``: sim_node + one policy_node process per robot, metrics, clean shutdown."""
import importlib.util
import json
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from test_ros_support import ROOT, make_test_model, ros_env


def fleet_cmd(*args, limit=300):
    return ["timeout", "-k", "5", str(limit), sys.executable, "-m", "drl_maca.cli", "fleet", *args]


def live_processes_tagged(tag: str) -> list:
    """Live processes whose environment holds FLEET_TEST_TAG=tag (the fleet and its nodes)."""
    want = f"FLEET_TEST_TAG={tag}".encode()
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if want in (d / "environ").read_bytes().split(b"\0"):
                    if (d / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                        found.append(int(d.name))
            except OSError:
                pass
    return found


def test_fleet_circle_4_robots_completes_and_prints_metrics(tmp_path):
    model = make_test_model(tmp_path / "model")
    tag = uuid.uuid4().hex
    res = subprocess.run(
        fleet_cmd("--scenario", "circle", "--robots", "4", "--model", str(model), "--json",
                  "--record", str(tmp_path / "run.mcap"), "--log-dir", str(tmp_path / "logs")),
        env=ros_env(FLEET_TEST_TAG=tag), cwd=ROOT, capture_output=True, text=True, timeout=320)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out
    assert "did not exit cleanly" not in out, out
    for line in ("success rate", "extra time", "extra distance", "average speed"):
        assert line in out
    if importlib.util.find_spec("drl_maca.ros.recorder") is None:
        assert "recording not available yet" in out
    data = json.loads([ln for ln in res.stdout.splitlines() if ln.startswith("{")][-1])
    m, s = data["metrics"], data["summary"]
    assert m["robots"] == 4 and sum(s["counts"].values()) == 4 and s["mode"] == "lockstep"
    assert 0.0 <= m["success_rate"] <= 1.0
    # every robot was driven by its own policy_node (a random-initialised net drives ~0.5 m/s)
    assert all(r["path_length_m"] > 1.0 for r in s["robots"]), s["robots"]
    logs = sorted(p.name for p in (tmp_path / "logs").iterdir())
    assert logs == ["policy_node_0.log", "policy_node_1.log", "policy_node_2.log", "policy_node_3.log",
                    "sim_node.log"]
    assert "stopped:" in (tmp_path / "logs" / "policy_node_0.log").read_text()
    time.sleep(0.5)
    assert live_processes_tagged(tag) == []


def test_fleet_interrupted_stops_every_node(tmp_path):
    tag = uuid.uuid4().hex
    proc = subprocess.Popen(
        fleet_cmd("--scenario", "circle", "--robots", "3", "--controller", "straight", "--mode", "realtime",
                  "--record", str(tmp_path / "interrupted.mcap"), "--log-dir", str(tmp_path / "logs")),
        env=ros_env(FLEET_TEST_TAG=tag), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    sim_log = tmp_path / "logs" / "sim_node.log"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:  # until the episode runs
        if sim_log.exists() and "episode 0 begins" in sim_log.read_text():
            break
        time.sleep(0.2)
    time.sleep(3.0)
    assert len(live_processes_tagged(tag)) >= 5  # timeout wrapper/fleet + sim + 3 policies
    proc.send_signal(signal.SIGINT)  # timeout forwards it to the fleet
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130, out
    assert "interrupted" in out
    time.sleep(0.5)
    assert live_processes_tagged(tag) == []


def test_fleet_without_model_is_a_usage_error(tmp_path):
    res = subprocess.run(fleet_cmd("--robots", "2", "--model", str(tmp_path / "nope"), limit=60),
                         env=ros_env(), cwd=ROOT, capture_output=True, text=True, timeout=90)
    assert res.returncode == 2
    assert "no model at" in res.stderr and "--controller straight" in res.stderr


def test_the_simulator_mounts_the_laser_where_the_model_had_it(tmp_path):
    """The fleet passes the model's ``laser.offset`` to sim_node (0.08 m: models/stage1 and the
    earlier releases); without a model, or with a model.json that does not say, the simulator's
    default stays."""
    import math

    from drl_maca.ros import fleet
    from drl_maca.rl.model_io import save_model
    from drl_maca.rl.network import PolicyNet
    from drl_maca.rl.normalizer import ObsNormalizer

    model = tmp_path / "ahead"
    save_model(model, PolicyNet(512, 3, 1.0, 1.0, seed=0), None, ObsNormalizer(), {"note": "t"},
               laser={"beams": 512, "fov_rad": math.pi, "range_max": 4.0, "offset": 0.08})
    args = fleet.build_parser().parse_args(["--scenario", "circle"])
    assert fleet.model_laser_offset(str(model)) == 0.08
    cmd = fleet.sim_command(args, 4, fleet.model_laser_offset(str(model)))
    assert cmd[cmd.index("laser_offset:=0.08") - 1] == "-p"
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "model.json").write_text("{not json")
    for missing in (None, str(tmp_path / "nowhere"), str(broken)):
        assert fleet.model_laser_offset(missing) is None
    assert not any(a.startswith("laser_offset") for a in fleet.sim_command(args, 4, None))
    # the scanner's errors go to sim_node, the gap filter to every policy_node
    assert not any(a.startswith(("scan_noise", "scan_dropout")) for a in fleet.sim_command(args, 4, None))
    assert not any(a.startswith("fill_gaps") for a in fleet.policy_command(args, 0, "m"))
    noisy = fleet.build_parser().parse_args(["--scan-noise", "0.02", "--scan-dropout", "0.05",
                                             "--fill-gaps", "3"])
    cmd = fleet.sim_command(noisy, 4, None)
    assert "scan_noise:=0.02" in cmd and "scan_dropout:=0.05" in cmd
    assert "fill_gaps:=3" in fleet.policy_command(noisy, 1, "m")
    assert fleet.main(["--scan-dropout", "1.5", "--no-record"]) == 2


def test_each_policy_node_gets_its_robots_footprint_for_the_shield():
    """The shield is policy_node's default; the fleet passes every robot's footprint (a disc's
    radius, a rectangle's half sizes); --no-shield turns it off in every node, --no-recovery the
    stall recovery."""
    from drl_maca.ros import fleet
    from drl_maca.sim.scenario_io import resolve_scenario

    sc = resolve_scenario("heterogeneous", None)(np.random.default_rng(0))
    args = fleet.build_parser().parse_args(["--scenario", "heterogeneous"])
    disc = next(r for r in sc.robots if r.shape == "disc")
    rect = next(r for r in sc.robots if r.shape == "rect")
    assert f"robot_radius:={disc.radius!r}" in fleet.policy_command(args, 0, "m", disc)
    cmd = fleet.policy_command(args, 1, "m", rect)
    half = sorted([0.5 * float(rect.size[0]), 0.5 * float(rect.size[1])])
    got = [float(a.split(":=")[1]) for a in cmd if a.startswith(("robot_half_length", "robot_half_width"))]
    assert "robot_radius:=0.0" in cmd and sorted(got) == pytest.approx(half)
    assert not any(a.startswith("shield") for a in cmd)
    off = fleet.build_parser().parse_args(["--no-shield"])
    cmd = fleet.policy_command(off, 0, "m", disc)
    assert "shield:=false" in cmd and not any(a.startswith("robot_") for a in cmd)
    # the stall recovery is policy_node's default too; --no-recovery turns it off
    assert not any(a.startswith("recovery") for a in fleet.policy_command(args, 0, "m", disc))
    cmd = fleet.policy_command(fleet.build_parser().parse_args(["--no-recovery"]), 0, "m", disc)
    assert "recovery:=false" in cmd and "shield:=false" not in cmd


def test_a_fleet_whose_robots_carry_another_scanner_reprojects_it(tmp_path):
    """--scanner-offset 0.1 --scanner-fov 270 --scanner-beams 768: sim_node renders that scanner
    (its log says so) and every policy_node re-projects its scans to the model's laser (0.04 m
    ahead); the episode runs to its metrics over DDS. Usage errors are refused up front."""
    from drl_maca.ros import fleet

    args = fleet.build_parser().parse_args(["--scanner-offset", "0.1", "--scanner-fov", "270",
                                            "--scanner-beams", "768"])
    cmd = fleet.sim_command(args, 2, 0.04)
    assert "laser_offset:=0.1" in cmd and "laser_beams:=768" in cmd and "laser_offset:=0.04" not in cmd
    assert "scanner_x:=0.1" in fleet.policy_command(args, 0, "m")
    model = make_test_model(tmp_path / "model")
    logs = tmp_path / "logs"
    res = subprocess.run(
        fleet_cmd("--scenario", "circle", "--robots", "2", "--model", str(model), "--no-record",
                  "--scanner-offset", "0.1", "--scanner-fov", "270", "--scanner-beams", "768",
                  "--log-dir", str(logs)),
        env=ros_env(), cwd=ROOT, capture_output=True, text=True, timeout=320)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out
    assert "success rate" in out
    assert "laser 768 beams / 270 deg at 0.1 m ahead" in (logs / "sim_node.log").read_text()
    for i in range(2):
        assert "scans re-projected" in (logs / f"policy_node_{i}.log").read_text()
    for bad in (["--scanner-fov", "270"], ["--scanner-offset", "-1"]):
        r = subprocess.run(fleet_cmd("--controller", "straight", *bad, limit=60), env=ros_env(), cwd=ROOT,
                           capture_output=True, text=True, timeout=90)
        assert r.returncode == 2 and "--scanner" in r.stderr, r.stderr


def test_a_recorded_fleet_holds_the_simulator_until_the_recorder_reads_everything():
    """With --record the simulator gets wait_for_readers:=1 (its first step waits for the
    recorder on every scan and odom); the fleet reads the recorder's "matched" lines (the
    largest count per topic) before it starts the simulator."""
    from drl_maca.ros import fleet

    rec = fleet.build_parser().parse_args(["--record", "x.mcap"])
    assert "wait_for_readers:=1" in fleet.sim_command(rec, 3, None)
    off = fleet.build_parser().parse_args(["--no-record"])
    off.record = None  # what main() makes of --no-record
    assert not any(a.startswith("wait_for_readers") for a in fleet.sim_command(off, 3, None))
    log = ("[INFO] [1.0] [recorder]: recording /diagnostics (diagnostic_msgs/msg/DiagnosticArray)\n"
           "[INFO] [1.1] [recorder]: matched 2 publisher(s) on /diagnostics\n"
           "[INFO] [1.2] [recorder]: matched 1 publisher(s) on /robot_0/cmd_vel\n"
           "[INFO] [1.5] [recorder]: matched 3 publisher(s) on /diagnostics\n")
    assert fleet.recorder_matches(log) == {"/diagnostics": 3, "/robot_0/cmd_vel": 1}
    assert fleet.recorder_matches("recording /robot_0/scan (sensor_msgs/msg/LaserScan)") == {}
