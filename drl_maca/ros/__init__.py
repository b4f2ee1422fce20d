"""ROS 2 side of drl_maca: the only package that imports rclpy.

* :mod:`drl_maca.ros.policy_node` -- one per robot: scan + odom + goal -> cmd_vel.
* :mod:`drl_maca.ros.sim_node` -- the simulator as N ROS robots (scan, odom, TF, /clock, markers,
  per-robot episode information).
* :mod:`drl_maca.ros.fleet` -- ``drl-maca fleet``: sim_node + one policy_node process per robot.
* :mod:`drl_maca.ros.msgs` -- message <-> numpy conversions, REP 117, scan resampling.
* :mod:`drl_maca.ros.qos` -- the QoS profile of every topic.

:func:`run_node` is the common ``main()`` body of the nodes: rclpy start-up without rclpy's own
signal handlers (so that a node can still publish its last zero command after SIGINT/SIGTERM),
a spin loop that ends on SIGINT/SIGTERM, then ``node.close()``, ``destroy_node`` and
``rclpy.try_shutdown``. Importing this package imports nothing heavy.
"""
from __future__ import annotations

import signal
import sys
from typing import Callable, Optional, Sequence

#: ``FASTDDS_BUILTIN_TRANSPORTS`` of every node the project starts (fleet, tests, make): UDP only
#: (no shared-memory segments, fragile in containers) with 4 MiB socket buffers. With the
#: system default (212,992 bytes) the receive buffer of a trainer_node reading two 20-robot
#: simulators overflowed on this machine (/proc/net/udp counted 1,278 drops in one benchmark)
#: and every lost scan stalled lockstep for a 0.25 s resend. The kernel caps the request at
#: ``net.core.rmem_max`` / ``wmem_max`` (4 MiB here; raise them with sysctl where smaller).
FASTDDS_TRANSPORTS = "UDPv4?sockets_size=4194304"

#: Executors a node can be spun with (ROS parameter ``executor``).
EXECUTORS = ("events", "single")
#: How long one spin_once waits at most, i.e. the latency of reacting to a signal [s].
SPIN_PERIOD = 0.1


def make_executor(kind: str, context=None):
    """``"events"``: rclpy.experimental.EventsExecutor (a third of the CPU per message of the
    single-threaded executor, see docs/ros.md); ``"single"``: SingleThreadedExecutor."""
    import rclpy.executors

    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    if kind == "single":
        return rclpy.executors.SingleThreadedExecutor(context=context)
    raise ValueError(f"executor must be one of {EXECUTORS}, got {kind!r}")


#: Environment variable: the PID of a supervising process (drl-maca fleet); a node started with
#: it asks the kernel for SIGTERM when that process dies, so no node outlives its supervisor.
PARENT_ENV = "DRL_MACA_PARENT_PID"


def die_with_parent() -> None:
    """Linux: get SIGTERM when the process named by ``$DRL_MACA_PARENT_PID`` dies (no orphans)."""
    import os

    want = os.environ.get(PARENT_ENV)
    if not want or not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if str(os.getppid()) != want:  # the supervisor died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


def run_node(factory: Callable, args: Optional[Sequence[str]] = None, name: str = "node") -> int:
    """Create the node with ``factory()`` and spin it until SIGINT/SIGTERM or rclpy shutdown.

    The node may define ``close()`` (called while the context is still valid, e.g. to publish
    a zero Twist) and an ``executor_kind`` attribute (``"events"`` or ``"single"``).

    Returns the process exit status: 0 after a signal or a normal end, 1 when the node could
    not be created (the reason is printed), 2 for invalid parameters (ValueError).
    """
    import rclpy
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    die_with_parent()
    argv = list(sys.argv if args is None else args)
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = {"signal": None}

    def on_signal(signum, _frame):
        stop["signal"] = signum

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    node = None
    executor = None
    status = 0
    try:
        try:
            node = factory()
        except ValueError as exc:
            print(f"{name}: invalid configuration: {exc}", file=sys.stderr, flush=True)
            return 2
        except Exception as exc:  # noqa: BLE001 -- e.g. a model that cannot be loaded
            print(f"{name}: cannot start: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
            return 1
        executor = make_executor(getattr(node, "executor_kind", "events"))
        executor.add_node(node)
        while stop["signal"] is None and rclpy.ok() and not getattr(node, "finished", False):
            executor.spin_once(timeout_sec=SPIN_PERIOD)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                if hasattr(node, "close") and rclpy.ok():
                    node.close()
            except Exception as exc:  # noqa: BLE001 -- shutting down anyway
                print(f"{name}: error while closing: {exc}", file=sys.stderr, flush=True)
            if executor is not None:
                try:
                    executor.remove_node(node)
                except Exception:  # noqa: BLE001
                    pass
            node.destroy_node()
        if executor is not None:
            try:
                executor.shutdown()
            except Exception:  # noqa: BLE001
                pass
        rclpy.try_shutdown()
        for s, h in previous.items():
            signal.signal(s, h)
    return status


def exit_now(status: int) -> None:
    """End the process at once with ``status`` after flushing stdout/stderr.

    Skips the interpreter's teardown: unloading torch and ONNX Runtime takes ~0.6 s on an idle
    machine and many seconds when dozens of nodes stop together, long after the node has already
    published its last command and left the ROS graph."""
    import os

    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:  # noqa: BLE001
            pass
    os._exit(int(status))


def declare(node, name: str, default, description: str, read_only: bool = False):
    """Declare a ROS parameter with a default and a description (units in the text); returns
    its value (as overridden by ``--ros-args -p name:=value`` or a parameter file)."""
    from rcl_interfaces.msg import ParameterDescriptor

    desc = ParameterDescriptor(description=description, read_only=read_only)
    return node.declare_parameter(name, default, desc).value
