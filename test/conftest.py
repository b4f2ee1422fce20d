"""Session-wide test set-up: ROS 2 middleware environment and markers.

``make test`` already exports these variables; setting them here too makes a plain
``.venv/bin/python -m pytest`` behave the same. Nothing here imports rclpy, numba or torch.
"""
import os
import sys
from pathlib import Path

# UDP only (no Fast DDS shared-memory segments) with large socket buffers (as every node the
# project starts, drl_maca.ros.FASTDDS_TRANSPORTS) and a DDS domain of this test session, so
# that concurrent test runs on one machine do not discover each other's nodes.
from drl_maca.ros import FASTDDS_TRANSPORTS  # noqa: E402  (imports no rclpy)

os.environ.setdefault("FASTDDS_BUILTIN_TRANSPORTS", FASTDDS_TRANSPORTS)
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
if "ROS_DOMAIN_ID" not in os.environ:
    os.environ["ROS_DOMAIN_ID"] = str(os.getpid() % 102)
# The PyPI ROS wheels keep their ament index in <venv>/share but do not set AMENT_PREFIX_PATH.
if "AMENT_PREFIX_PATH" not in os.environ and (Path(sys.prefix) / "share" / "ament_index").is_dir():
    os.environ["AMENT_PREFIX_PATH"] = sys.prefix


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "slow: takes tens of seconds or more (e.g. a real colcon build); runs by default"
    )


def pytest_report_header(config):
    return (
        f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} "
        f"FASTDDS_BUILTIN_TRANSPORTS={os.environ.get('FASTDDS_BUILTIN_TRANSPORTS')} "
        f"AMENT_PREFIX_PATH={os.environ.get('AMENT_PREFIX_PATH')}"
    )
