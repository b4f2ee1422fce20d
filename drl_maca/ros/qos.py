"""QoS profiles of every drl_maca topic (one place, so publishers and subscribers always match).

Rules (REP 2003 "Sensor Data and Map QoS Settings" and the nav2 conventions):

* **Sensor streams** (``scan``, ``odom``): publishers use *reliable* keep-last-5 (what REP 2003
  asks of drivers, compatible with reliable and best-effort readers); subscribers use the
  *sensor-data* profile (best effort keep-last-5), compatible with both kinds of publishers.
  Delivery to a best-effort reader is best effort either way, which is what a 10 Hz control
  loop wants: a lost scan is replaced by the next one.
* **Goals** (``goal_pose``): the sim publishes *reliable transient-local* depth 1 so that a
  policy node that starts late still receives the current goal. A transient-local reader cannot
  receive from a volatile publisher (RViz's "2D Goal Pose", ``ros2 topic pub``), and a volatile
  reader gets no stored sample, so the policy node subscribes twice: one transient-local and one
  volatile reader on the same topic. A goal that arrives on both is recognised as the same goal
  (same position and stamp) and handled once.
* **Commands** (``cmd_vel``): reliable keep-last-10 volatile (the ROS default): lockstep
  simulation counts commands, so they must not be dropped.
* **/clock**: reliable keep-last-1 publisher (rclpy's time source reads it best effort).
* **/tf**: reliable keep-last-100; **/tf_static**: reliable transient-local depth 1 holding
  one message with every static transform (the tf2 static-broadcaster convention).
* **Episode results** (``robot_<i>/episode``, ``episode_summary``): reliable transient-local
  depth 1, so a monitor that connects late still gets the last result.
* **Per-step information** (``robot_<i>/step_info``): reliable keep-last-100.
* **/diagnostics**: reliable transient-local keep-last-10 (diagnostic_updater's depth; latched
  so that a late monitor or recorder gets every node's latest status; volatile readers match).
* **Markers**: reliable keep-last-5 (RViz's default reliable reader connects).
* **Training** (``sim_info``, ``train_step``): reliable transient-local depth 1 (a trainer that
  starts or restarts later gets the current one); trainer_node reads scan and odom *reliably*
  (keep-last-20): a training sample must not be lost.
"""
from __future__ import annotations

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)


def _profile(depth: int, reliable: bool = True, latched: bool = False) -> QoSProfile:
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


#: Subscribers of sensor streams (scan, odom): best effort, volatile, keep last 5.
SENSOR_SUB = qos_profile_sensor_data
#: Publishers of sensor streams (scan, odom): reliable, volatile, keep last 5 (REP 2003).
SENSOR_PUB = _profile(5)
#: goal_pose publisher of the simulator and the policy node's first goal reader.
GOAL_LATCHED = _profile(1, latched=True)
#: The policy node's second goal reader (receives from volatile publishers such as RViz).
GOAL_VOLATILE = _profile(1)
#: cmd_vel publishers and subscribers.
CMD = _profile(10)
#: /clock publisher.
CLOCK = _profile(1)
#: /diagnostics publisher (diagnostic_msgs/DiagnosticArray; diagnostic_updater's depth 10),
#: transient-local: a monitor or recorder that joins late gets each node's latest statuses
#: (volatile readers such as diagnostic_aggregator still match).
DIAGNOSTICS = _profile(10, latched=True)
#: /tf publisher.
TF = _profile(100)
#: /tf_static publisher.
TF_STATIC = _profile(1, latched=True)
#: Episode results (per robot and the summary).
EPISODE = _profile(1, latched=True)
#: Per-step reward / termination information.
STEP_INFO = _profile(100)
#: visualization_msgs/MarkerArray.
MARKERS = _profile(5)
#: sim_node's per-step ``train_step`` (sim_mode train): the latest one for a late trainer.
TRAIN_STEP = _profile(1, latched=True)
#: trainer_node's readers of scan / odom: reliable, deep enough for one step and its resends.
TRAIN_SENSOR_SUB = _profile(20)

__all__ = ["SENSOR_SUB", "SENSOR_PUB", "GOAL_LATCHED", "GOAL_VOLATILE", "CMD", "CLOCK", "TF",
           "TF_STATIC", "EPISODE", "STEP_INFO", "MARKERS", "TRAIN_STEP", "TRAIN_SENSOR_SUB"]
