"""What a user meets at the node's start and stop, from rclpy: a clean stop says nothing alarming,
and a transform latched on /tf_static before the node starts (published once, as
static_transform_publisher and robot_state_publisher do) is there for the first inputs."""

from __future__ import annotations

import time

import pytest

CONNECT_TIMEOUT_S = 60.0
ANSWER_TIMEOUT_S = 10.0


def _detections(frames, stamp_ns: int, frame_id: str = "camera"):
    from grasp_harness.planner import detection_array, detection_from_frame
    return detection_array([detection_from_frame(f, f"det{i}", "opengl", class_id=f.obj_name)
                            for i, f in enumerate(frames)], stamp_ns, frame_id)


@pytest.fixture
def planner(ros_context):
    from grasp_harness.planner import PlannerClient
    client = PlannerClient(ros_context)
    yield client
    client.close()


@pytest.mark.parametrize("discovery", ["LOCALHOST", "SUBNET"])
def test_a_clean_stop_logs_no_error(start_node, planner, monkeypatch, ho3d_mini_frames, discovery):
    """Started, one detection answered, stopped with SIGINT: exit 0 and no ERROR line, on loopback
    alone (where no interface joins multicast) and on the whole subnet (the default)."""
    from grasp_harness.env import wait_until
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", discovery)
    node = start_node({"num_samples": 2})
    assert wait_until(lambda: planner.connected() or not node.alive(), CONNECT_TIMEOUT_S), node.log_text()
    stamp = 1_000_000_000
    answer = None
    for _ in range(3):  # an input sent before the node matched the publisher is lost
        planner.detections_pub.publish(_detections(ho3d_mini_frames[:1], stamp))
        answer = planner.wait_for("answers", stamp, ANSWER_TIMEOUT_S / 3)
        if answer is not None:
            break
    assert answer is not None, node.log_text()
    assert node.stop() == 0, node.log_text()
    log = node.log_path.read_text(errors="replace")
    assert "generate_grasps" in log, "the node's log lacks its start-up lines: not the log of this node"
    errors = [line for line in log.splitlines() if "ERROR" in line]
    assert errors == [], "\n".join(errors)


def test_a_static_transform_published_once_before_the_start_is_applied_at_once(start_node, planner, ros_context,
                                                                                ho3d_mini_frames):
    """/tf_static base_link -> camera published once, before the node starts; an input sent 0.5 s
    after the node's readers match is answered in base_link, with the transform applied. (Without
    a prompt HEARTBEAT from rclpy's writer the latched sample comes one heartbeat period, 3 s,
    after the match, and such an input is dropped as no_transform.)"""
    import numpy as np
    from grasp_harness.env import wait_until
    from grasp_harness.planner import transform
    from tf2_msgs.msg import TFMessage
    offset = np.array([0.25, -0.5, 1.0])
    planner.tf_static_pub.publish(TFMessage(transforms=[
        transform("base_link", "camera", 0, offset, np.array([0.0, 0.0, 0.0, 1.0]))]))
    node = start_node({"num_samples": 2, "target_frame": "base_link", "transform_timeout": 0.1})
    assert wait_until(lambda: (planner.connected() and planner.tf_static_pub.get_subscription_count() > 0)
                      or not node.alive(), CONNECT_TIMEOUT_S), node.log_text()
    matched = time.monotonic()
    time.sleep(0.5)
    stamp = 2_000_000_000
    sent = time.monotonic()
    planner.detections_pub.publish(_detections(ho3d_mini_frames[:1], stamp))
    answer = planner.wait_for("answers", stamp, ANSWER_TIMEOUT_S)
    assert answer is not None, f"the input sent {sent - matched:.2f} s after the match was dropped:\n{node.log_text()}"
    assert answer.header.frame_id == "base_link"
    assert len(answer.objects) == 1 and len(answer.objects[0].grasps) == 2
    # the same detection in camera coordinates: every wrist sits `offset` away in base_link
    assert node.stop() == 0
    from grasp_harness.planner import PlannerClient
    plain_node = start_node({"num_samples": 2})
    other = PlannerClient(ros_context, node_name="plain_planner")
    try:
        assert wait_until(lambda: other.connected() or not plain_node.alive(), CONNECT_TIMEOUT_S)
        plain = None
        for _ in range(3):
            other.detections_pub.publish(_detections(ho3d_mini_frames[:1], stamp))
            plain = other.wait_for("answers", stamp, ANSWER_TIMEOUT_S / 3)
            if plain is not None:
                break
    finally:
        other.close()
    assert plain is not None and plain.header.frame_id == "camera"

    def wrists(a):
        return {g.sample_index: np.array([g.joints[0].x, g.joints[0].y, g.joints[0].z]) for g in a.objects[0].grasps}

    moved, base = wrists(answer), wrists(plain)
    assert moved.keys() == base.keys()
    for index in base:
        np.testing.assert_allclose(moved[index] - base[index], offset, atol=1e-6)
