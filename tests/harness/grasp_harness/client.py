"""An rclpy node that feeds the grasp node object pose + box pairs and collects its answers.

Answers are received on an executor thread and time-stamped there (time.perf_counter_ns), so the
latency of an answer does not wait on what the publishing thread is doing.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped
from grasp_pose_msgs.msg import HandGraspArray, ObjectBox
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .messages import BOX_TOPIC, GRIPPER_POSES_TOPIC, HANDS_TOPIC, POSE_TOPIC, stamp_to_ns
from .raw_answers import HandGrasps, read_hand_grasp_array
from .spinning import BackgroundSpin

# What a client takes as the answer to a pair: the hands as rclpy's message objects (what the
# harness scores), the hands' bytes read into numpy (raw_answers), or only the gripper poses (what a
# planner may need alone, far cheaper for rclpy to turn into Python objects): (type, topic, reader
# of a raw subscription's bytes or None).
ANSWER_TOPICS = {"hands": (HandGraspArray, HANDS_TOPIC, None),
                 "hands_raw": (HandGraspArray, HANDS_TOPIC, read_hand_grasp_array),
                 "gripper_poses": (PoseArray, GRIPPER_POSES_TOPIC, None)}

RELIABILITIES = {"reliable": ReliabilityPolicy.RELIABLE, "best_effort": ReliabilityPolicy.BEST_EFFORT}

# A reader made after the client connected: the node's writers were matched long before, so rclpy
# counts them at once, while the node learns of the new reader only when its announcement has
# reached it and been processed. A pair published in between is answered past that reader, and the
# node draws no markers while it knows no reader of grasp/markers (a golden check in CI lost its
# first MarkerArray so). The client's own readers are announced with its pose and box writers,
# which the node must know before it can answer at all (wait_for_node's shorter settle).
NEW_READER_SETTLE_S = 1.0


def make_qos(reliability: str = "reliable", depth: int = 100) -> QoSProfile:
    if reliability not in RELIABILITIES:
        raise ValueError(f"reliability must be one of {sorted(RELIABILITIES)}, got {reliability!r}")
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=RELIABILITIES[reliability], durability=DurabilityPolicy.VOLATILE)


@dataclass
class Answer:
    received_ns: int  # perf_counter_ns when the callback ran (a raw one: once it read the bytes)
    message: HandGraspArray | PoseArray | HandGrasps


class GraspClient:
    """Publishes on object/pose + object/box and takes the answers `answers` names
    (ANSWER_TOPICS: grasp/hands by default), under `namespace`."""

    def __init__(self, context, namespace: str = "", qos: QoSProfile | None = None,
                 node_name: str = "grasp_harness", answers: str = "hands"):
        if answers not in ANSWER_TOPICS:
            raise ValueError(f"answers must be one of {sorted(ANSWER_TOPICS)}, got {answers!r}")
        self.qos = qos or make_qos()
        self.node = rclpy.create_node(node_name, namespace=namespace or "/", context=context,
                                      start_parameter_services=False)
        self.pose_pub = self.node.create_publisher(PoseStamped, POSE_TOPIC, self.qos)
        self.box_pub = self.node.create_publisher(ObjectBox, BOX_TOPIC, self.qos)
        self._answers: dict[int, list[Answer]] = {}
        self._order: list[int] = []
        self._cond = threading.Condition()
        self.unreadable = 0  # raw answers the reader refused
        answer_type, answer_topic, self._read_raw = ANSWER_TOPICS[answers]
        self.answer_sub = self.node.create_subscription(answer_type, answer_topic, self._on_answer, self.qos,
                                                        raw=self._read_raw is not None)
        self.spinner = BackgroundSpin(self.node, "grasp_client_spin")

    # --- receiving -------------------------------------------------------------------------
    def _on_answer(self, msg: HandGraspArray | PoseArray | bytes) -> None:
        if self._read_raw is not None:
            try:
                msg = self._read_raw(msg)
            except ValueError:  # counted; raised here it would stop the spinning thread
                self.unreadable += 1
                return
            received, stamp = time.perf_counter_ns(), msg.stamp_ns
        else:
            received, stamp = time.perf_counter_ns(), stamp_to_ns(msg.header.stamp)
        with self._cond:
            self._answers.setdefault(stamp, []).append(Answer(received, msg))
            self._order.append(stamp)
            self._cond.notify_all()

    def answers_for(self, stamp_ns: int) -> list[Answer]:
        with self._cond:
            return list(self._answers.get(stamp_ns, ()))

    def all_answers(self) -> dict[int, list[Answer]]:
        with self._cond:
            return {k: list(v) for k, v in self._answers.items()}

    def answer_count(self) -> int:
        with self._cond:
            return len(self._order)

    def wait_for_answer(self, stamp_ns: int, timeout_s: float, nth: int = 0) -> Answer | None:
        """The `nth` answer (0: the first) to the input of this stamp, once it came; None when it
        did not within the time."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while len(self._answers.get(stamp_ns, ())) <= nth:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._answers[stamp_ns][nth]

    def wait_for_stamps(self, stamps: set[int], timeout_s: float) -> set[int]:
        """Waits until every stamp in `stamps` was answered or the time is up; returns the missing."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                missing = {s for s in stamps if s not in self._answers}
                left = deadline - time.monotonic()
                if not missing or left <= 0:
                    return missing
                self._cond.wait(left)

    # --- publishing ------------------------------------------------------------------------
    def publish_pair(self, pose: PoseStamped, box: ObjectBox) -> int:
        """Publishes pose then box; returns perf_counter_ns taken just before the first publish."""
        sent = time.perf_counter_ns()
        self.pose_pub.publish(pose)
        self.box_pub.publish(box)
        return sent

    # --- graph -----------------------------------------------------------------------------
    def node_is_connected(self) -> bool:
        """The grasp node subscribes both inputs and publishes the answers we subscribe."""
        return (self.pose_pub.get_subscription_count() > 0
                and self.box_pub.get_subscription_count() > 0
                and self.answer_sub.get_publisher_count() > 0)

    def wait_for_node(self, timeout_s: float, node_process=None) -> None:
        """Blocks until node_is_connected(); raises with the node's log if it exits or times out."""
        deadline = time.monotonic() + timeout_s
        while not self.node_is_connected():
            if node_process is not None and not node_process.alive():
                raise RuntimeError(f"the node exited with code {node_process.process.returncode} "
                                   f"before connecting; its log:\n{node_process.log_text()}")
            if time.monotonic() >= deadline:
                log = f"; its log:\n{node_process.log_text()}" if node_process is not None else ""
                raise TimeoutError(
                    f"no grasp node on {self.pose_pub.topic_name}, {self.box_pub.topic_name} and "
                    f"{self.answer_sub.topic_name} after {timeout_s:.0f} s{log}")
            time.sleep(0.05)
        # Discovery runs separately in each direction: our reader seeing the node's writer does not
        # mean the node's writer has seen our reader yet. A short settle keeps the first answers
        # from going to nobody (the graph offers no view of the remote writer's matches).
        time.sleep(0.2)

    def close(self) -> None:
        """Stops the spinning thread, then the node (a thread left inside rclpy aborts the process
        at exit)."""
        self.spinner.close()
        self.node.destroy_node()
