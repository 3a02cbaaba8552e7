"""`ros2 bag record/play` for the node's topics, with the rosbags package (ros2bag is not on PyPI).

Bags are rosbag2 version 9 (what Jazzy writes), sqlite3 or MCAP, messages stored as the CDR bytes
that came off the wire. The custom grasp_pose_msgs types are registered from msg/, and vision_msgs
(which rosbags' Jazzy store lacks) from upstream_interfaces/, so the bag's message definitions and
type hashes are the ones rosidl computes.
"""

from __future__ import annotations

import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from .env import REPO
from .messages import BOX_TOPIC, HANDS_TOPIC, MARKERS_TOPIC, POSE_TOPIC, TOPIC_TYPES, \
    import_message_type, stamp_to_ns
from .spinning import BackgroundSpin

MSG_DIR = REPO / "msg" / "msg"
CUSTOM_PACKAGE = "grasp_pose_msgs"
# message packages not in rosbags' Jazzy store: package -> its .msg folder
UPSTREAM_MSG_DIRS = {"vision_msgs": REPO / "upstream_interfaces" / "vision_msgs" / "msg"}
BAG_VERSION = 9  # rosbag2 in Jazzy writes version 9
STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}
RECORDED_TOPICS = (POSE_TOPIC, BOX_TOPIC, HANDS_TOPIC, MARKERS_TOPIC)
INPUT_TOPICS = (POSE_TOPIC, BOX_TOPIC)


def project_typestore(msg_dir: Path = MSG_DIR):
    """Jazzy's standard types, plus vision_msgs and grasp_pose_msgs read from their .msg files."""
    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for package, folder in {**UPSTREAM_MSG_DIRS, CUSTOM_PACKAGE: Path(msg_dir)}.items():
        found = sorted(folder.glob("*.msg"))
        if not found:
            raise FileNotFoundError(f"no .msg files in {folder}")
        for path in found:
            types.update(get_types_from_msg(path.read_text(), f"{package}/msg/{path.stem}"))
    store.register(types)
    return store


def _qos_time(duration) -> QosTime:
    ns = int(duration.nanoseconds)
    return QosTime(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)


def qos_to_rosbags(profile: QoSProfile) -> Qos:
    """An rclpy QoS (as discovered on the graph) in rosbags' terms, as rosbag2 stores it."""
    return Qos(
        history=QosHistory[profile.history.name],
        depth=int(profile.depth),
        reliability=QosReliability[profile.reliability.name],
        durability=QosDurability[profile.durability.name],
        deadline=_qos_time(profile.deadline),
        lifespan=_qos_time(profile.lifespan),
        liveliness=QosLiveliness[profile.liveliness.name],
        liveliness_lease_duration=_qos_time(profile.liveliness_lease_duration),
        avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions),
    )


class BagWriter:
    """A rosbag2 bag being written: one connection per topic, added with the QoS offered on it."""

    def __init__(self, path: Path, storage: str = "sqlite3", typestore=None):
        if storage not in STORAGES:
            raise ValueError(f"storage must be one of {sorted(STORAGES)}, got {storage!r}")
        self.typestore = typestore or project_typestore()
        self.writer = Writer(Path(path), version=BAG_VERSION, storage_plugin=STORAGES[storage])
        self.writer.open()
        self.connections = {}
        self._lock = threading.Lock()

    def has_topic(self, topic: str) -> bool:
        return topic in self.connections

    def add_topic(self, topic: str, type_name: str, offered_qos: list[Qos]) -> None:
        with self._lock:
            if topic not in self.connections:
                self.connections[topic] = self.writer.add_connection(
                    topic, type_name, typestore=self.typestore, offered_qos_profiles=offered_qos)

    def write(self, topic: str, timestamp_ns: int, data: bytes) -> None:
        with self._lock:
            self.writer.write(self.connections[topic], timestamp_ns, data)

    def close(self) -> None:
        with self._lock:
            self.writer.close()


def _absolute(namespace: str, topic: str) -> str:
    namespace = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{namespace}/{topic}"


def record(context, out: Path, storage: str = "sqlite3", duration_s: float | None = None,
           namespace: str = "", stop: threading.Event | None = None,
           topics: tuple[str, ...] = RECORDED_TOPICS, reliability: str = "reliable") -> dict[str, int]:
    """Records the node's topics into a new bag at `out` until `duration_s` passed or `stop` is set
    (SIGINT/SIGTERM set it when called from the main thread). Returns messages per topic.

    Like rosbag2, each message is stamped with its receive time and every topic a publisher was
    seen on gets a connection, with the QoS profiles its publishers offered.
    """
    stop = stop or threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    bag = BagWriter(out, storage)
    node = rclpy.create_node("grasp_harness_bag_record", context=context,
                             start_parameter_services=False)
    counts = {}
    try:
        names = {topic: _absolute(namespace, topic) for topic in topics}
        for topic, name in names.items():
            counts[name] = 0
            node.create_subscription(import_message_type(TOPIC_TYPES[topic]), name,
                                     _recording_callback(node, bag, name, TOPIC_TYPES[topic], counts),
                                     _recording_qos(reliability), raw=True)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = None if duration_s is None else time.monotonic() + duration_s
        while not stop.is_set() and (deadline is None or time.monotonic() < deadline):
            executor.spin_once(timeout_sec=0.05)
            _add_discovered_topics(node, bag, names)
        executor.shutdown(timeout_sec=1.0)
    finally:
        node.destroy_node()
        bag.close()
    return counts


def _recording_qos(reliability: str) -> QoSProfile:
    """Reliable by default (the node's default; nothing lost under load); best_effort also reads a
    node whose qos_reliability is best_effort, which a reliable reader would not match. A deep
    history keeps bursts (500 pairs) queued until the executor takes them."""
    policies = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}
    if reliability not in policies:
        raise ValueError(f"reliability must be one of {sorted(policies)}, got {reliability!r}")
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=policies[reliability], durability=DurabilityPolicy.VOLATILE)


def _offered_qos(node, name: str) -> list[Qos]:
    return [qos_to_rosbags(info.qos_profile) for info in node.get_publishers_info_by_topic(name)]


def _recording_callback(node, bag: BagWriter, name: str, type_name: str, counts: dict):
    def on_message(data: bytes) -> None:
        received = time.time_ns()
        if not bag.has_topic(name):
            bag.add_topic(name, type_name, _offered_qos(node, name))
        bag.write(name, received, data)
        counts[name] += 1
    return on_message


def _add_discovered_topics(node, bag: BagWriter, names: dict[str, str]) -> None:
    for topic, name in names.items():
        if not bag.has_topic(name):
            offered = _offered_qos(node, name)
            if offered:
                bag.add_topic(name, TOPIC_TYPES[topic], offered)


@dataclass(frozen=True)
class BagMessage:
    topic: str
    type_name: str
    timestamp_ns: int
    data: bytes


def read_messages(path: Path) -> list[BagMessage]:
    """Every message of a bag in timestamp order, as stored (CDR bytes)."""
    with Reader(Path(path)) as reader:
        return [BagMessage(conn.topic, conn.msgtype, timestamp, bytes(data))
                for conn, timestamp, data in reader.messages()]


def input_topic_of(bag_topic: str) -> str | None:
    """object/pose or object/box when `bag_topic` is one of them under any namespace."""
    for topic in INPUT_TOPICS:
        if bag_topic == f"/{topic}" or bag_topic.endswith(f"/{topic}"):
            return topic
    return None


def header_stamp_ns(message: BagMessage) -> int:
    """The header stamp of a stamped message in the bag."""
    msg = deserialize_message(message.data, import_message_type(message.type_name))
    return stamp_to_ns(msg.header.stamp)


def play(context, path: Path, timing: str = "as_fast_as_possible", namespace: str = "",
         connect_timeout_s: float = 30.0, answers_timeout_s: float | None = None) -> dict:
    """Publishes the bag's object/pose and object/box messages, under `namespace`.

    timing: "recorded" keeps the recorded gaps between messages; "as_fast_as_possible" does not.
    With answers_timeout_s, also waits that long (at most) for a grasp/hands answer to every pair
    and reports how many came. Returns counts.
    """
    if timing not in ("recorded", "as_fast_as_possible"):
        raise ValueError(f"timing must be 'recorded' or 'as_fast_as_possible', got {timing!r}")
    messages = [m for m in read_messages(path) if input_topic_of(m.topic)]
    if not messages:
        raise ValueError(f"{path}: no object/pose or object/box messages to play")
    node = rclpy.create_node("grasp_harness_bag_play", context=context,
                             start_parameter_services=False)
    qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    answers = None
    try:
        publishers = {topic: node.create_publisher(import_message_type(TOPIC_TYPES[topic]),
                                                   _absolute(namespace, topic), qos)
                      for topic in INPUT_TOPICS}
        if answers_timeout_s:
            answers = _AnswerCounter(node, _absolute(namespace, HANDS_TOPIC))
        _wait_for_subscribers(publishers.values(), connect_timeout_s)
        if answers is not None:
            _wait_for(lambda: answers.sub.get_publisher_count() > 0, connect_timeout_s,
                      f"no publisher on {_absolute(namespace, HANDS_TOPIC)}")
        stamps = _publish_in_order(publishers, messages, timing)
        _wait_for_delivery(publishers.values(), connect_timeout_s)
        report = {"published": len(messages), "pairs": len(stamps)}
        if answers is not None:
            report["answered"] = answers.wait(stamps, answers_timeout_s)
        return report
    finally:
        if answers is not None:
            answers.close()
        node.destroy_node()


def _publish_in_order(publishers: dict, messages: list[BagMessage], timing: str) -> set[int]:
    first_ns = messages[0].timestamp_ns
    start = time.perf_counter_ns()
    stamps = set()
    for message in messages:
        if timing == "recorded":
            delay = (start + (message.timestamp_ns - first_ns) - time.perf_counter_ns()) / 1e9
            if delay > 0:
                time.sleep(delay)
        publishers[input_topic_of(message.topic)].publish(message.data)
        stamps.add(header_stamp_ns(message))
    return stamps


def _wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() >= deadline:
            raise TimeoutError(f"{what} after {timeout_s:.0f} s")
        time.sleep(0.05)


def _wait_for_delivery(publishers, timeout_s: float) -> None:
    """Waits until every subscriber has acknowledged every message (reliable QoS). Without it the
    player can exit with messages still unacknowledged, and a subscriber that missed a packet (a
    busy machine) never gets it resent: a CI run once saw a play lose messages that way."""
    for pub in publishers:
        if not pub.wait_for_all_acked(Duration(seconds=timeout_s)):
            raise TimeoutError(f"{pub.topic_name}: messages still unacknowledged after {timeout_s:.0f} s")


def _wait_for_subscribers(publishers, timeout_s: float) -> None:
    for pub in publishers:
        _wait_for(lambda: pub.get_subscription_count() > 0, timeout_s,
                  f"no subscriber on {pub.topic_name}")


class _AnswerCounter:
    """Counts grasp/hands answers by stamp on a thread of its own while the bag plays."""

    def __init__(self, node, topic: str):
        from grasp_pose_msgs.msg import HandGraspArray
        self.stamps: set[int] = set()
        self._cond = threading.Condition()
        self.sub = node.create_subscription(HandGraspArray, topic, self._on_answer, 1000)
        self._spin = BackgroundSpin(node, "bag_answer_counter_spin")

    def _on_answer(self, msg) -> None:
        with self._cond:
            self.stamps.add(stamp_to_ns(msg.header.stamp))
            self._cond.notify_all()

    def wait(self, stamps: set[int], timeout_s: float) -> int:
        """How many of `stamps` were answered once all were, or after `timeout_s`."""
        with self._cond:
            self._cond.wait_for(lambda: stamps <= self.stamps, timeout_s)
            return len(stamps & self.stamps)

    def close(self) -> None:
        self._spin.close()
