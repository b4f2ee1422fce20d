"""Launch sim_node and one policy_node per robot (needs a full ROS 2 install with `launch_ros`).

    ros2 launch drl_maca fleet.launch.py robots:=10 scenario:=circle mode:=realtime
    ros2 launch drl_maca fleet.launch.py robots:=4 model:=/path/to/model mode:=lockstep

Arguments: ``robots`` (policy nodes robot_0 .. robot_<robots-1>; must match the scenario's
policy-driven robots), ``scenario`` (name or .yaml file), ``mode`` (realtime | lockstep),
``seed``, ``model`` (empty: the shipped model), ``controller`` (learned | straight),
``episodes`` (0 = forever), ``laser_offset`` (the robots' laser mount ahead of their centre
[m]; empty: the simulator's default, 0.04, where the shipped model drives; 0.08 for
models/stage1), ``scanner_fov_deg`` and ``scanner_beams`` (empty: the model's 180 deg and 512
beams; with ``laser_offset`` they give the robots another scanner than the model's laser,
which every policy node then re-projects to the model's laser origin, as ``drl-maca fleet
--scanner-offset``), ``scan_noise`` [m] and ``scan_dropout`` (the simulated scanner's range
noise std and share of missing returns; default 0, exact scans), ``shield`` (true | false:
policy_node's safety shield, default true, with the training robot's 0.12 m disc), ``recovery``
(true | false: policy_node's stall recovery, default true). Every policy node runs with ``use_sim_time`` in namespace
``/robot_<i>``. Without ``ros2 launch`` use ``drl-maca fleet`` (same processes, plus metrics).
"""
import math

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def _nodes(context):
    robots = int(LaunchConfiguration("robots").perform(context))
    scenario = LaunchConfiguration("scenario").perform(context)
    mode = LaunchConfiguration("mode").perform(context)
    seed = int(LaunchConfiguration("seed").perform(context))
    model = LaunchConfiguration("model").perform(context)
    controller = LaunchConfiguration("controller").perform(context)
    episodes = int(LaunchConfiguration("episodes").perform(context))
    laser_offset = LaunchConfiguration("laser_offset").perform(context).strip()
    sim_params = {"scenario": scenario, "num_robots": robots, "mode": mode, "seed": seed,
                  "episodes": episodes}
    fov_deg = LaunchConfiguration("scanner_fov_deg").perform(context).strip()
    beams = LaunchConfiguration("scanner_beams").perform(context).strip()
    shield = LaunchConfiguration("shield").perform(context).strip().lower()
    if shield not in ("true", "false"):
        raise ValueError(f"shield must be true or false, got {shield!r}")
    recovery = LaunchConfiguration("recovery").perform(context).strip().lower()
    if recovery not in ("true", "false"):
        raise ValueError(f"recovery must be true or false, got {recovery!r}")
    policy_params = {"shield": shield == "true", "recovery": recovery == "true"}
    for key in ("scan_noise", "scan_dropout"):  # the simulated scanner's errors
        sim_params[key] = float(LaunchConfiguration(key).perform(context))
    if laser_offset:
        sim_params["laser_offset"] = float(laser_offset)
    if fov_deg or beams:  # the robots' own scanner: the policies re-project it
        if not laser_offset:
            raise ValueError("scanner_fov_deg / scanner_beams need laser_offset (where the scanner sits)")
        sim_params["laser_fov"] = math.radians(float(fov_deg or 180.0))
        sim_params["laser_beams"] = int(beams or 512)
        policy_params["scanner_x"] = float(laser_offset)
    actions = [
        Node(package="drl_maca", executable="sim_node", name="sim_node", output="screen",
             parameters=[sim_params]),
    ]
    for i in range(robots):
        actions.append(
            Node(package="drl_maca", executable="policy_node", name="policy_node",
                 namespace=f"robot_{i}", output="screen",
                 parameters=[{"use_sim_time": True, "model": model, "controller": controller,
                              "seed": seed + i, **policy_params}]))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("robots", default_value="10", description="number of robots"),
        DeclareLaunchArgument("scenario", default_value="circle", description="scenario name or .yaml file"),
        DeclareLaunchArgument("mode", default_value="realtime", description="realtime or lockstep"),
        DeclareLaunchArgument("seed", default_value="0", description="simulator seed"),
        DeclareLaunchArgument("model", default_value="", description="model directory (empty: shipped model)"),
        DeclareLaunchArgument("controller", default_value="learned", description="learned or straight"),
        DeclareLaunchArgument("shield", default_value="true",
                              description="policy_node's safety shield (true | false)"),
        DeclareLaunchArgument("recovery", default_value="true",
                              description="policy_node's stall recovery (true | false)"),
        DeclareLaunchArgument("episodes", default_value="0", description="episodes (0 = forever)"),
        DeclareLaunchArgument("laser_offset", default_value="",
                              description="laser mount ahead of the robot centre [m] (empty: 0.04)"),
        DeclareLaunchArgument("scanner_fov_deg", default_value="",
                              description="the robots' own scanner: field of view [deg] (empty: 180)"),
        DeclareLaunchArgument("scanner_beams", default_value="",
                              description="the robots' own scanner: beams (empty: 512)"),
        DeclareLaunchArgument("scan_noise", default_value="0.0",
                              description="std of the simulated scanner's range noise [m] (0: exact)"),
        DeclareLaunchArgument("scan_dropout", default_value="0.0",
                              description="probability that a simulated beam reports no return"),
        OpaqueFunction(function=_nodes),
    ])
