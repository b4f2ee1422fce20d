"""MCAP recording of drl_maca runs: :class:`McapRecorder` (library) and the ``recorder`` node.

The files are rosbag2-compatible MCAP (the layout ``ros2 bag record -s mcap`` writes): profile
``ros2``, one ``ros2msg`` schema per message type (the root ``.msg`` text, then every dependency
after a line of 80 ``=`` and ``MSG: pkg/Name``), ``cdr`` messages (the raw bytes DDS delivered),
channel metadata ``offered_qos_profiles`` (a YAML list of the publishers' QoS profiles, integer
enums and ``sec``/``nsec`` durations as rosbag2 writes them), ``log_time`` = reception time and
``publish_time`` = the publisher's send (source) time, both in ns since the epoch (as rosbag2).
Chunked (zstd when ``zstandard`` is installed), with message indexes and a summary section.

Node::

    python -m drl_maca.ros.recorder --ros-args -p output:=run.mcap [-p topics:="['/a','/b']"]

records every topic matching ``include_regex`` (default: ``robot_<i>/...``, ``/episode_summary``,
``/clock``, ``/tf``, ``/tf_static``, ``/markers``, ``/diagnostics``) as it is discovered, or the
``topics`` list. It logs ``matched <n> publisher(s) on <topic>`` each time a subscription has
matched more publishers than before (polled every 0.2 s).
Each subscription is raw (``raw=True``: no deserialisation) with the publishers' reliability and
durability (as rosbag2's adaptive QoS does), so latched goals and episode results are captured.

Crash safety: SIGINT / SIGTERM close the file properly (summary + index, in a ``finally``).
A chunk is closed every ``chunk_period`` seconds or ``chunk_size`` bytes and written to disk at
once; after SIGKILL (or a power cut) everything before the last chunk boundary is recoverable
with :func:`recover` (``drl-maca replay --recover BAG``), which reads the chunks sequentially
and writes a new valid, indexed file.
"""
from __future__ import annotations

import importlib
import os
import re
import sys
import threading
import time
from pathlib import Path
from typing import Optional

#: Topics the node records by default (full names).
DEFAULT_INCLUDE = r"^/(robot_\d+/.*|episode_summary|clock|tf|tf_static|markers|diagnostics)$"
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
               "int32", "uint32", "int64", "uint64", "string", "wstring"}
_SEP = "=" * 80


def _share_dirs() -> list:
    dirs = []
    for prefix in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) + [sys.prefix]:
        if prefix and Path(prefix, "share").is_dir() and Path(prefix, "share") not in dirs:
            dirs.append(Path(prefix, "share"))
    return dirs


def msg_text(msgtype: str) -> str:
    """The ``.msg`` text of ``pkg/msg/Name`` or ``pkg/Name`` (from ``<prefix>/share``)."""
    pkg, name = msgtype.split("/")[0], msgtype.split("/")[-1]
    for share in _share_dirs():
        f = share / pkg / "msg" / f"{name}.msg"
        if f.is_file():
            return f.read_text()
    raise FileNotFoundError(f"no {pkg}/msg/{name}.msg under the share/ directories of "
                            f"AMENT_PREFIX_PATH ({os.environ.get('AMENT_PREFIX_PATH', '')}); "
                            "source the ROS environment (or export AMENT_PREFIX_PATH=$VIRTUAL_ENV)")


def _field_types(text: str, pkg: str) -> list:
    """Complex field types (``pkg/Name``) referenced by a ``.msg`` text, in order."""
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) < 2 or "=" in parts[1] or (len(parts) > 2 and parts[2].startswith("=")):
            continue  # a constant (TYPE NAME=VALUE)
        typ = re.sub(r"\[.*?\]$", "", parts[0])
        typ = re.sub(r"<=\d+$", "", typ)
        if typ in _PRIMITIVES:
            continue
        if typ == "Header":
            typ = "std_msgs/Header"
        elif "/" not in typ:
            typ = f"{pkg}/{typ}"
        out.append(typ.replace("/msg/", "/"))
    return out


def schema_text(msgtype: str) -> str:
    """rosbag2's ``ros2msg`` schema of ``msgtype``: root text, then each dependency once (DFS)."""
    root = msgtype.replace("/msg/", "/")
    parts, seen = [msg_text(root)], {root}

    def visit(typ: str, text: str):
        for dep in _field_types(text, typ.split("/")[0]):
            if dep not in seen:
                seen.add(dep)
                t = msg_text(dep)
                parts.append(f"{_SEP}\nMSG: {dep}\n{t}")
                visit(dep, t)

    visit(root, parts[0])
    return "\n".join(p.rstrip("\n") for p in parts) + "\n"


def _duration_yaml(d, indent: str) -> str:
    ns = int(getattr(d, "nanoseconds", 0))
    if ns == 0:  # rmw's "unspecified" / infinite as rosbag2 writes it
        sec, nsec = 2147483647, 4294967295
    else:
        sec, nsec = divmod(ns, 10**9)
    return f"\n{indent}  sec: {sec}\n{indent}  nsec: {nsec}"


def qos_yaml(profiles) -> str:
    """``offered_qos_profiles`` of rosbag2 (a YAML list) for rclpy QoSProfile objects."""
    out = []
    for q in profiles:
        out.append(
            f"- history: {int(q.history)}\n  depth: {int(q.depth)}\n"
            f"  reliability: {int(q.reliability)}\n  durability: {int(q.durability)}\n"
            f"  deadline:{_duration_yaml(q.deadline, '  ')}\n"
            f"  lifespan:{_duration_yaml(q.lifespan, '  ')}\n"
            f"  liveliness: {int(q.liveliness)}\n"
            f"  liveliness_lease_duration:{_duration_yaml(q.liveliness_lease_duration, '  ')}\n"
            f"  avoid_ros_namespace_conventions: {'true' if q.avoid_ros_namespace_conventions else 'false'}")
    return "\n".join(out) if out else "[]"


class McapRecorder:
    """Writes raw CDR messages into a rosbag2-compatible MCAP file (thread-safe).

    Args:
        path: output file (its directory is created).
        chunk_size: close a chunk after this many bytes.
        chunk_period: close a chunk (and write it to disk) at the first message this many seconds
            after the last chunk boundary; bounds what a SIGKILL can lose (0: size only).
    """

    def __init__(self, path, chunk_size: int = 256 * 1024, chunk_period: float = 1.0):
        from mcap.writer import CompressionType, Writer

        if chunk_size <= 0 or chunk_period < 0:
            raise ValueError(f"McapRecorder: need chunk_size > 0 and chunk_period >= 0, got "
                             f"{chunk_size}, {chunk_period}")
        try:
            import zstandard  # noqa: F401

            comp = CompressionType.ZSTD
        except ImportError:
            comp = CompressionType.NONE
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=comp)
        self._writer.start(profile="ros2", library="drl_maca recorder (mcap python)")
        self._schemas: dict = {}
        self._channels: dict = {}
        self.counts: dict = {}
        self._lock = threading.Lock()
        self._period = float(chunk_period)
        self._last_chunk = time.monotonic()
        self.finished = False

    def add_topic(self, topic: str, msgtype: str, offered_qos: str = "[]") -> int:
        """Register ``topic`` (type ``pkg/msg/Name``); returns its channel id (idempotent)."""
        with self._lock:
            if topic in self._channels:
                return self._channels[topic]
            name = msgtype if "/msg/" in msgtype else msgtype.replace("/", "/msg/", 1)
            if name not in self._schemas:
                self._schemas[name] = self._writer.register_schema(
                    name=name, encoding="ros2msg", data=schema_text(name).encode())
            cid = self._writer.register_channel(
                topic=topic, message_encoding="cdr", schema_id=self._schemas[name],
                metadata={"offered_qos_profiles": offered_qos})
            self._channels[topic] = cid
            self.counts[topic] = 0
            return cid

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: Optional[int] = None) -> None:
        """Append one CDR-serialised message of a registered topic."""
        with self._lock:
            if self.finished:
                return
            cid = self._channels[topic]
            self._writer.add_message(channel_id=cid, log_time=int(log_time_ns), data=bytes(data),
                                     publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                                     sequence=self.counts[topic])
            self.counts[topic] += 1
            now = time.monotonic()
            if self._period and now - self._last_chunk >= self._period:
                self._close_chunk()
                self._last_chunk = now

    def _close_chunk(self) -> None:
        fin = getattr(self._writer, "_Writer__finalize_chunk", None)
        if fin is not None:
            fin()
        self._file.flush()

    def flush(self) -> None:
        """Close the current chunk and write it to disk."""
        with self._lock:
            if not self.finished:
                self._close_chunk()

    def finish(self) -> None:
        """Write the summary section and close the file (idempotent)."""
        with self._lock:
            if self.finished:
                return
            self.finished = True
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
            self._file.close()


def recover(path, out) -> dict:
    """Rewrite a possibly truncated MCAP file (e.g. a recorder killed with SIGKILL) into a valid,
    indexed one: reads records sequentially (no summary needed) up to the first damaged one and
    copies every message of every complete chunk. Returns ``{"messages": n, "channels": m}``."""
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import Writer

    if Path(path).resolve() == Path(out).resolve():
        raise ValueError(f"recover: the output must be a new file, not the input {path}")
    schemas, channels, n = {}, {}, 0
    with open(path, "rb") as src, open(out, "wb") as dst:
        w = Writer(dst)
        w.start(profile="ros2", library="drl_maca recover (mcap python)")
        sid_map, cid_map = {}, {}
        try:
            for rec in StreamReader(src, skip_magic=False, emit_chunks=False).records:
                if isinstance(rec, Schema):
                    schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    channels[rec.id] = rec
                elif isinstance(rec, Message):
                    ch = channels.get(rec.channel_id)
                    if ch is None:
                        continue
                    if ch.id not in cid_map:
                        sc = schemas.get(ch.schema_id)
                        if sc is not None and sc.id not in sid_map:
                            sid_map[sc.id] = w.register_schema(sc.name, sc.encoding, sc.data)
                        cid_map[ch.id] = w.register_channel(ch.topic, ch.message_encoding,
                                                            sid_map.get(ch.schema_id, 0), ch.metadata)
                    w.add_message(cid_map[ch.id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    n += 1
        except Exception:  # noqa: BLE001 -- McapError, EOFError, ...: the truncated tail
            pass
        w.finish()
    return {"messages": n, "channels": len(cid_map)}


# ---------------------------------------------------------------------- the node
def _make_node():
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    from . import declare

    class RecorderNode(Node):
        executor_kind = "single"

        def __init__(self):
            super().__init__("recorder")
            out = declare(self, "output", "", "output .mcap file (default out/rec_<time>.mcap)")
            self.include = re.compile(declare(self, "include_regex", DEFAULT_INCLUDE,
                                              "record discovered topics whose full name matches"))
            topics = declare(self, "topics", [""], "topics to record (empty: include_regex)")
            self.fixed = [t for t in topics if t]
            period = declare(self, "chunk_period", 1.0, "close a chunk at least every ... [s]")
            if not out:
                out = f"out/rec_{time.strftime('%Y%m%d_%H%M%S')}.mcap"
            self.recorder = McapRecorder(out, chunk_period=float(period))
            self.subs = {}
            self.matched = {}
            self._poll()
            self.create_timer(0.2, self._poll)
            self.get_logger().info(f"recording to {self.recorder.path}")

        def _poll(self):
            self._report_matches()
            for topic, types in self.get_topic_names_and_types():
                if topic in self.subs or not types:
                    continue
                if self.fixed and topic not in self.fixed:
                    continue
                if not self.fixed and not self.include.match(topic):
                    continue
                pubs = self.get_publishers_info_by_topic(topic)
                if not pubs:
                    continue
                offered = [p.qos_profile for p in pubs]
                reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
                latched = all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
                qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                                 reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)
                try:
                    pkg, _, name = types[0].split("/")
                    cls = getattr(importlib.import_module(f"{pkg}.msg"), name)
                except (ImportError, AttributeError, ValueError) as exc:
                    self.get_logger().warning(f"cannot record {topic} ({types[0]}): {exc}")
                    self.subs[topic] = None
                    continue
                self.recorder.add_topic(topic, types[0], qos_yaml(offered))
                self.subs[topic] = self.create_subscription(cls, topic, self._cb(topic), qos, raw=True)
                self.get_logger().info(f"recording {topic} ({types[0]})")

        def _report_matches(self):
            # "matched <n> publisher(s) on <topic>" each time a subscription has more matched
            # publishers than before: what a supervisor waits for before the run starts
            # (drl_maca.ros.fleet), since a volatile message sent before the match is not recorded
            for topic, sub in self.subs.items():
                if sub is None:
                    continue
                n = sub.get_publisher_count()
                if n > self.matched.get(topic, 0):
                    self.matched[topic] = n
                    self.get_logger().info(f"matched {n} publisher(s) on {topic}")

        def _cb(self, topic):
            rec = self.recorder

            def cb(data, info):
                # as rosbag2: log_time = reception, publish_time = the publisher's send time
                recv = info.get("received_timestamp") or time.time_ns()
                rec.write(topic, data, recv, info.get("source_timestamp") or recv)
            return cb

        def close(self):
            self.recorder.finish()
            n = sum(self.recorder.counts.values())
            self.get_logger().info(f"recorded {n} messages on {len(self.recorder.counts)} topics "
                                   f"to {self.recorder.path}")

    return RecorderNode()


def main(args=None) -> int:
    from . import run_node

    holder = {}

    def factory():
        holder["node"] = _make_node()
        return holder["node"]

    try:
        return run_node(factory, args, name="recorder")
    finally:
        node = holder.get("node")
        if node is not None:
            node.recorder.finish()  # idempotent: also when close() was skipped


if __name__ == "__main__":
    sys.exit(main())
