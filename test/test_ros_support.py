"""Helpers of the ROS tests (imported by test_ros_*.py): node processes, a test-side rclpy bus.

Every node runs as a separate OS process under ``timeout -k``, over real Fast DDS (UDP), in a
DDS domain of this test run (120..219, away from the 0..101 that conftest / make use), so
concurrent runs on the machine do not see each other.
"""
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from drl_maca.ros import FASTDDS_TRANSPORTS

ROOT = Path(__file__).resolve().parent.parent
DOMAIN_ID = 120 + os.getpid() % 100


def ros_env(**extra) -> dict:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(DOMAIN_ID), FASTDDS_BUILTIN_TRANSPORTS=FASTDDS_TRANSPORTS,
               RMW_IMPLEMENTATION="rmw_fastrtps_cpp", PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    env.update({k: str(v) for k, v in extra.items()})
    return env


class NodeProcess:
    """``timeout -k KILL_AFTER LIMIT python -m MODULE --ros-args ...`` with its output in a log
    file. GNU timeout also arms the KILL_AFTER timer when it forwards a SIGINT/SIGTERM: a node
    that needs longer to stop (trainer_node finishes its PPO update first) needs a larger one."""

    def __init__(self, module: str, ros_args: list, log: Path, limit: int = 240, env=None,
                 kill_after: int = 5):
        self.log = log
        self._fh = open(log, "wb")
        cmd = ["timeout", "-k", str(kill_after), str(limit), sys.executable, "-m", module,
               "--ros-args", *ros_args]
        # timeout makes itself a process-group leader: killpg reaches the node too.
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self._fh,
                                     stderr=subprocess.STDOUT, env=env or ros_env(), cwd=ROOT)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def signal(self, sig) -> None:
        """To the node (timeout forwards SIGINT/SIGTERM to it)."""
        self.proc.send_signal(sig)

    def kill(self) -> None:
        """SIGKILL to the node and its timeout wrapper (the whole process group)."""
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self.proc.wait(10)

    def stop(self, timeout: float = 10.0) -> int:
        if self.alive():
            self.signal(signal.SIGINT)
            try:
                return self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.kill()
        self._fh.close()
        return self.proc.returncode

    def text(self) -> str:
        self._fh.flush()
        return self.log.read_text(errors="replace")


class Bus:
    """The test's own rclpy node (own context, this run's domain) and an executor to spin it."""

    def __init__(self, name: str = "ros_test"):
        import rclpy
        import rclpy.executors

        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=DOMAIN_ID)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)

    def now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def spin(self, seconds: float, every=None, period: float = 0.1) -> None:
        """Spin for ``seconds``; call ``every()`` each ``period`` seconds meanwhile."""
        self.spin_until(lambda: False, seconds, every, period)

    def spin_until(self, cond, timeout: float, every=None, period: float = 0.1) -> bool:
        """Spin until ``cond()`` or ``timeout``; call ``every()`` each ``period`` seconds."""
        end = time.monotonic() + timeout
        nxt = time.monotonic()
        while time.monotonic() < end:
            if cond():
                return True
            if every is not None and time.monotonic() >= nxt:
                every()
                nxt = time.monotonic() + period
            self.executor.spin_once(timeout_sec=0.01)
        return bool(cond())

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def make_test_model(directory: Path) -> Path:
    """A random-initialised model in the real format (the shipped model comes later)."""
    from drl_maca.rl.model_io import save_model
    from drl_maca.rl.network import PolicyNet, ValueNet
    from drl_maca.rl.normalizer import ObsNormalizer

    save_model(directory, PolicyNet(512, 3, 1.0, 1.0, seed=0), ValueNet(512, 3, seed=0),
               ObsNormalizer(), {"note": "random initialisation, for tests"})
    return directory


def test_domain_is_private_to_this_run():
    env = ros_env()
    assert 120 <= DOMAIN_ID <= 219 and env["ROS_DOMAIN_ID"] == str(DOMAIN_ID)
    assert env["FASTDDS_BUILTIN_TRANSPORTS"] == FASTDDS_TRANSPORTS == "UDPv4?sockets_size=4194304"


_SOCKET_PROBE = r'''
import os, subprocess, time, rclpy
rclpy.init()
node = rclpy.create_node("socket_probe")
try:
    time.sleep(0.5)
    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    lines = subprocess.run(["ss", "-uamne"], capture_output=True, text=True).stdout.splitlines()
    for i, line in enumerate(lines):
        if any(f"ino:{x} " in line + " " for x in inodes):
            mem = line if "skmem" in line else (lines[i + 1] if i + 1 < len(lines) else "")
            print("RB", mem.split("rb", 1)[1].split(",", 1)[0])
finally:
    node.destroy_node()
    rclpy.try_shutdown()
'''


def test_nodes_get_large_udp_receive_buffers():
    """FASTDDS_TRANSPORTS reaches Fast DDS: the UDP sockets a node opens for user data get a
    receive buffer of min(4 MiB, net.core.rmem_max) (the kernel reports twice what was set),
    not the system default of ~208 KiB under which a trainer reading two simulators lost
    scans."""
    import shutil

    rmem_max = int(Path("/proc/sys/net/core/rmem_max").read_text())
    default = int(Path("/proc/sys/net/core/rmem_default").read_text())
    if shutil.which("ss") is None or rmem_max <= default:
        pytest.skip("needs `ss` and net.core.rmem_max above rmem_default")
    out = subprocess.run(["timeout", "-k", "5", "60", sys.executable, "-c", _SOCKET_PROBE],
                         env=ros_env(), capture_output=True, text=True, timeout=90)
    sizes = [int(line.split()[1]) for line in out.stdout.splitlines() if line.startswith("RB ")]
    assert sizes, f"no UDP socket of the node found; stdout {out.stdout!r} stderr {out.stderr[-2000:]!r}"
    expected = 2 * min(4194304, rmem_max)
    assert max(sizes) == expected, sizes
    # and without the option the same node keeps the default (the check can fail)
    out0 = subprocess.run(["timeout", "-k", "5", "60", sys.executable, "-c", _SOCKET_PROBE],
                          env=ros_env(FASTDDS_BUILTIN_TRANSPORTS="UDPv4"), capture_output=True,
                          text=True, timeout=90)
    sizes0 = [int(line.split()[1]) for line in out0.stdout.splitlines() if line.startswith("RB ")]
    assert sizes0 and max(sizes0) < expected, sizes0
