"""The real node (target/release/grasp_pose_gen node) seen from rclpy: it starts and answers, its
graph is what the README says, a default-QoS subscriber hears it, and the optical convention is
the OpenGL one turned by diag(1, -1, -1). Each test runs its own node on a fresh ROS_DOMAIN_ID."""

from __future__ import annotations

import time

import numpy as np

CONNECT_TIMEOUT_S = 60.0
ANSWER_TIMEOUT_S = 10.0


def _connect(start_node, client_factory, params, namespace="", ros_args=()):
    node = start_node(params, ros_args=ros_args)
    client = client_factory(namespace=namespace)
    client.wait_for_node(CONNECT_TIMEOUT_S, node)
    return node, client


def _ask(client, frames, convention="opengl", k=None):
    """Publishes frames one by one (video stamps), each after the previous answer; returns the
    FrameResults."""
    from grasp_harness.replay import ReplaySettings, publish_frames
    settings = ReplaySettings(k=k or 1, convention=convention, timeout_s=ANSWER_TIMEOUT_S)
    return publish_frames(client, frames, settings)


def test_node_starts_and_answers_every_pair(start_node, client_factory, default_model,
                                            ho3d_mini_frames):
    frames = ho3d_mini_frames[:6]
    node, client = _connect(start_node, client_factory, {"num_samples": 4, "seed": 7})
    results = _ask(client, frames, k=4)
    assert node.alive()
    for r in results:
        assert r.answered, f"{r.frame.key}: {r.problem or 'no answer'}"
        g = r.grasps
        assert g.object_name == r.frame.obj_name and g.frame_id == "ho3d_camera"
        assert g.model_id and sorted(g.sample_indices.tolist()) == [0, 1, 2, 3]
        assert g.joints.shape == (4, 21, 3) and np.all(np.isfinite(g.joints))
        # a hand near its object: every joint within half a metre of the box centre
        centre = r.frame.obj_corners.mean(axis=0)
        assert np.linalg.norm(g.joints - centre, axis=-1).max() < 0.5
        np.testing.assert_array_equal(g.mano_betas, np.zeros((4, 10)))
    assert node.stop() == 0  # SIGINT is a clean shutdown


def test_graph_names_and_types(start_node, client_factory, default_model, ros_context):
    node, client = _connect(start_node, client_factory, {"num_samples": 1}, namespace="/robot",
                            ros_args=["-r", "__ns:=/robot"])
    expected = {
        "/robot/object/pose": ["geometry_msgs/msg/PoseStamped"],
        "/robot/object/box": ["grasp_pose_msgs/msg/ObjectBox"],
        "/robot/grasp/hands": ["grasp_pose_msgs/msg/HandGraspArray"],
        "/robot/grasp/markers": ["visualization_msgs/msg/MarkerArray"],
    }
    from grasp_harness.env import wait_until

    def graph_has_all():
        topics = dict(client.node.get_topic_names_and_types())
        return all(topics.get(name) == types for name, types in expected.items())

    assert wait_until(graph_has_all, 10), dict(client.node.get_topic_names_and_types())
    assert wait_until(lambda: ("grasp_pose_gen", "/robot") in
                      client.node.get_node_names_and_namespaces(), 10)
    # the node subscribes the inputs and publishes the outputs (not the other way round)
    node_subs = {t for t, _ in client.node.get_subscriber_names_and_types_by_node("grasp_pose_gen", "/robot")}
    node_pubs = {t for t, _ in client.node.get_publisher_names_and_types_by_node("grasp_pose_gen", "/robot")}
    assert {"/robot/object/pose", "/robot/object/box"} <= node_subs
    assert {"/robot/grasp/hands", "/robot/grasp/markers"} <= node_pubs


def test_a_default_qos_subscriber_receives_hands_and_markers(start_node, client_factory,
                                                             default_model, ros_context,
                                                             ho3d_mini_frames):
    """rclpy's default profile (reliable, volatile, keep last 10) matches the node's topics."""
    import rclpy
    from grasp_pose_msgs.msg import HandGraspArray
    from visualization_msgs.msg import MarkerArray
    from grasp_harness.client import NEW_READER_SETTLE_S
    from grasp_harness.env import wait_until
    node, client = _connect(start_node, client_factory, {"num_samples": 2})
    listener = rclpy.create_node("default_qos_listener", context=ros_context)
    got = {"hands": [], "markers": []}
    listener.create_subscription(HandGraspArray, "/grasp/hands", got["hands"].append, 10)
    listener.create_subscription(MarkerArray, "/grasp/markers", got["markers"].append, 10)
    client.spinner.executor.add_node(listener)
    assert wait_until(lambda: listener.count_publishers("/grasp/markers") > 0, 10)
    time.sleep(NEW_READER_SETTLE_S)  # the node learns of the second subscriber
    results = _ask(client, ho3d_mini_frames[:3], k=2)
    assert all(r.answered for r in results)
    assert wait_until(lambda: len(got["hands"]) >= 3 and len(got["markers"]) >= 3, 10), \
        {k: len(v) for k, v in got.items()}
    assert {h.header.stamp.sec for h in got["hands"]} == {r.stamp_ns // 10**9 for r in results}
    markers = got["markers"][0].markers
    assert markers and all(m.header.frame_id == "ho3d_camera" for m in markers)
    client.spinner.executor.remove_node(listener)
    listener.destroy_node()


def test_optical_input_gives_the_opengl_answer_turned(start_node, client_factory, default_model,
                                                      ho3d_mini_frames, domain_id):
    """Same seed and stamps: a node told input_convention optical, fed the frames turned by
    diag(1, -1, -1), answers the OpenGL node's hands turned the same way (the harness turns them
    back before comparing)."""
    frames = ho3d_mini_frames[::45][:6]
    answers = {}
    for convention in ("opengl", "optical"):
        node, client = _connect(start_node, client_factory,
                                {"num_samples": 3, "seed": 11, "input_convention": convention})
        results = _ask(client, frames, convention=convention, k=3)
        assert all(r.answered for r in results), [r.problem for r in results]
        answers[convention] = {r.frame.key: r.grasps.joints for r in results}
        node.stop()
        client.close()
    for key, joints in answers["opengl"].items():
        np.testing.assert_allclose(answers["optical"][key], joints, atol=2e-6)  # float32 joints


def test_unknown_parameter_fails_at_start_with_a_clear_message(start_node, default_model):
    from grasp_harness.env import wait_until
    node = start_node({"num_sample": 4})
    assert wait_until(lambda: not node.alive(), 20)
    assert node.stop() != 0
    assert "num_sample" in node.log_text() and "unknown parameter" in node.log_text()


def test_bag_record_of_a_live_node(start_node, client_factory, default_model, ho3d_mini_frames,
                                   domain_id, tmp_path):
    """bag.sh record beside a running node and a replay: one message per pair on each topic."""
    from conftest import bag_recording
    from grasp_harness.client import NEW_READER_SETTLE_S
    from grasp_harness.env import wait_until
    node, client = _connect(start_node, client_factory, {"num_samples": 2})
    with bag_recording(tmp_path / "bag", domain_id) as bag:
        # the recorder is up once it subscribes to the node's outputs and our inputs
        assert wait_until(lambda: client.pose_pub.get_subscription_count() >= 2
                          and client.node.count_subscribers("/grasp/markers") >= 1, 60)
        time.sleep(NEW_READER_SETTLE_S)  # the node learns of the recorder's readers
        results = _ask(client, ho3d_mini_frames[:5], k=2)
        assert all(r.answered for r in results)
        time.sleep(0.5)  # the last markers reach the recorder
    meta = bag["meta"]
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert counts == {"/object/pose": 5, "/object/box": 5, "/grasp/hands": 5, "/grasp/markers": 5}
