"""/diagnostics seen from rclpy with diagnostic_msgs, as rqt_robot_monitor or diagnostic_aggregator
would read it: one status a second named "<node>: grasp generation", OK while the node answers,
WARN in a period where inputs lack their transform or a burst overflows the decode queue, OK again
once the period is clean, with the model's hash and the serving kernel among its values. Each test
runs its own node on a fresh domain."""

from __future__ import annotations

import hashlib
import threading

import pytest

CONNECT_TIMEOUT_S = 60.0
REPORT_TIMEOUT_S = 10.0
STATUS_NAME = "grasp_pose_gen: grasp generation"


class DiagnosticsListener:
    """Collects the node's statuses from /diagnostics, on an executor thread of its own."""

    def __init__(self, context):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from grasp_harness.spinning import BackgroundSpin
        self.node = rclpy.create_node("diagnostics_listener", context=context,
                                      start_parameter_services=False)
        self._cond = threading.Condition()
        self.statuses = []
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_array, 10)
        self._spin = BackgroundSpin(self.node, "diagnostics_listener_spin")

    def _on_array(self, msg) -> None:
        with self._cond:
            self.statuses.extend(s for s in msg.status if s.name == STATUS_NAME)
            self._cond.notify_all()

    def wait_for(self, predicate, timeout_s: float = REPORT_TIMEOUT_S, after: int = 0):
        """The first status from index `after` on that satisfies `predicate`, or None."""
        def found():
            return next((s for s in self.statuses[after:] if predicate(s)), None)
        with self._cond:
            self._cond.wait_for(lambda: found() is not None, timeout_s)
            return found()

    def count(self) -> int:
        with self._cond:
            return len(self.statuses)

    def close(self) -> None:
        self._spin.close()
        self.node.destroy_node()


@pytest.fixture
def listener(ros_context):
    made = DiagnosticsListener(ros_context)
    yield made
    made.close()


@pytest.fixture
def planner(planner_factory):
    return planner_factory()


def _values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def _level(name: str):
    from diagnostic_msgs.msg import DiagnosticStatus
    return getattr(DiagnosticStatus, name)


def _detections(frames, stamp_ns: int):
    from grasp_harness.planner import frames_detection_array
    return frames_detection_array(frames, stamp_ns)


def _started(start_node, planner, params):
    from grasp_harness.env import wait_until
    node = start_node({"num_samples": 4, "stats_period": 0.0, **params})
    assert wait_until(lambda: planner.connected() or not node.alive(), CONNECT_TIMEOUT_S), \
        "the node's object/detections and grasp/detection_grasps never appeared"
    assert node.alive(), node.log_text()
    return node


def test_a_missing_transform_warns_for_its_period_and_the_values_name_the_model(
        start_node, planner, listener, ho3d_mini_frames):
    from grasp_harness.env import DEFAULT_MODEL
    node = _started(start_node, planner, {"target_frame": "base_link", "transform_timeout": 0.1})
    ok = listener.wait_for(lambda s: s.level == _level("OK"))
    assert ok is not None, node.log_text()
    values = _values(ok)
    weights = (DEFAULT_MODEL / "model.safetensors").read_bytes()
    assert values["model_sha256"] == hashlib.sha256(weights).hexdigest()
    assert values["lifecycle_state"] == "active"
    assert values["kernel"] in ("avx512", "avx2", "portable"), values
    assert values["queue_depth"] == "0"

    seen = listener.count()
    stamp = 40_000_000_000
    for i in range(3):  # no transform to base_link ever comes
        planner.detections_pub.publish(_detections(ho3d_mini_frames[:1], stamp + i))
    warn = listener.wait_for(lambda s: s.level == _level("WARN"), after=seen)
    assert warn is not None, node.log_text()
    assert "without a transform" in warn.message, warn.message
    assert _values(warn)["invalid_no_transform"].startswith(tuple("123")), _values(warn)

    # the next clean period is OK again: a level says how the last second went, not the past
    after_warn = listener.count()
    assert listener.wait_for(lambda s: s.level == _level("OK"), after=after_warn) is not None


def test_a_burst_that_overflows_the_decode_queue_warns_with_the_drops_counted(
        start_node, planner, listener, ho3d_mini_frames):
    node = _started(start_node, planner, {"queue_size": 1, "num_samples": 256, "oversample": 4})
    assert listener.wait_for(lambda s: s.level == _level("OK")) is not None, node.log_text()
    seen = listener.count()
    stamp = 50_000_000_000
    for i in range(40):
        planner.detections_pub.publish(_detections(ho3d_mini_frames[:4], stamp + i))
    warn = listener.wait_for(lambda s: s.level == _level("WARN") and "dropped" in s.message,
                             after=seen)
    assert warn is not None, node.log_text()
    values = _values(warn)
    assert values["dropped_decode_backlog"] != "0 (0 in period)", values
    assert int(values["answered_total"]) > 0, values
