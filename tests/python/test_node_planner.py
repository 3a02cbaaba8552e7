"""The node between perception and a planner, seen from rclpy: vision_msgs detections in (one bad
among good ones), answers in a target frame through a TF chain that moves between stamps, a missing
transform, the generate_grasps service with a good and a bad request, and gripper grasps that match
the README's formula computed here in numpy. Each test runs its own node on a fresh domain."""

from __future__ import annotations

import time

import numpy as np
import pytest

CONNECT_TIMEOUT_S = 60.0
ANSWER_TIMEOUT_S = 10.0
K = 4
TCP_OFFSET = 0.1034
PREGRASP = 0.1
MAX_WIDTH = 0.08


def _connect(start_node, planner_factory, params):
    from grasp_harness.env import wait_until
    node = start_node({"num_samples": K, "seed": 3, **params})
    planner = planner_factory()
    assert wait_until(lambda: planner.connected() or not node.alive(), CONNECT_TIMEOUT_S), \
        "the node's object/detections and grasp/detection_grasps never appeared"
    assert node.alive(), node.log_text()
    return node, planner


def _detections(frames, stamp_ns, frame_id="camera", bad_index=None):
    from grasp_harness.planner import frames_detection_array
    msg = frames_detection_array(frames, stamp_ns, frame_id)
    if bad_index is not None:
        msg.detections[bad_index].bbox.size.y = 0.0  # a box with no volume
    return msg


def _publish_until_answered(planner, msg, stamp_ns, attempts: int = 3):
    from grasp_harness.messages import stamp_to_ns
    assert stamp_to_ns(msg.header.stamp) == stamp_ns
    return planner.publish_until_answered(msg, ANSWER_TIMEOUT_S, attempts)


def _joints(hand_array) -> dict[int, np.ndarray]:
    return {g.sample_index: np.array([[p.x, p.y, p.z] for p in g.joints]) for g in hand_array.grasps}


def _quat_to_matrix(q) -> np.ndarray:
    from grasp_harness.geometry import quaternion_to_matrix
    return quaternion_to_matrix(np.array([q.x, q.y, q.z, q.w]))


def test_detections_are_answered_in_one_message_and_a_bad_one_is_skipped(start_node, planner_factory,
                                                                          ho3d_mini_frames):
    frames = [ho3d_mini_frames[0], ho3d_mini_frames[100], ho3d_mini_frames[200]]
    node, planner = _connect(start_node, planner_factory, {})
    stamp = 5_000_000_123
    answer = _publish_until_answered(planner, _detections(frames, stamp, bad_index=1), stamp)
    assert answer is not None, node.log_text()
    assert answer.header.frame_id == "camera" and answer.skipped == 1
    assert [o.detection_id for o in answer.objects] == ["det0", "det2"]
    assert [o.object_name for o in answer.objects] == [frames[0].obj_name, frames[2].obj_name]
    for obj in answer.objects:
        assert obj.requested == K and len(obj.grasps) == K and obj.message == ""
        scores = [g.score for g in obj.grasps]
        assert all(0.0 <= s <= 1.0 for s in scores), scores
        assert scores == sorted(scores, reverse=True), "ranking is on by default: best first"
        assert sorted(g.sample_index for g in obj.grasps) == list(range(K))
    # an empty array gets an empty answer
    empty = _publish_until_answered(planner, _detections([], stamp + 1), stamp + 1)
    assert empty is not None and list(empty.objects) == [] and empty.skipped == 0
    assert node.alive()


def test_gripper_grasps_follow_the_readme_formula(start_node, planner_factory, ho3d_mini_frames):
    from grasp_harness.planner import gripper_from_hand
    frames = ho3d_mini_frames[10:13]
    node, planner = _connect(start_node, planner_factory, {"gripper_tcp_offset": TCP_OFFSET,
                                                           "pregrasp_distance": PREGRASP,
                                                           "gripper_max_width": MAX_WIDTH})
    stamp = 7_000_000_000
    answer = _publish_until_answered(planner, _detections(frames, stamp), stamp)
    assert answer is not None, node.log_text()
    poses = planner.wait_for("gripper_poses", stamp, ANSWER_TIMEOUT_S)
    assert poses is not None and poses.header.frame_id == "camera"
    published = []
    for obj in answer.objects:
        for g in obj.grasps:
            joints = np.array([[p.x, p.y, p.z] for p in g.joints])
            expected = gripper_from_hand(joints, list(g.quality.fingertip_contact), TCP_OFFSET, PREGRASP, MAX_WIDTH)
            gg = g.gripper
            got = np.array([gg.pose.position.x, gg.pose.position.y, gg.pose.position.z])
            np.testing.assert_allclose(got, expected["position"], atol=1e-3)
            pre = np.array([gg.pregrasp_pose.position.x, gg.pregrasp_pose.position.y, gg.pregrasp_pose.position.z])
            np.testing.assert_allclose(pre, expected["pregrasp"], atol=1e-3)
            # a rotation error of 1e-3 rad moves a point 0.1 m away by 0.1 mm
            np.testing.assert_allclose(_quat_to_matrix(gg.pose.orientation), expected["rotation"], atol=1e-3)
            np.testing.assert_allclose([gg.approach.x, gg.approach.y, gg.approach.z], expected["approach"], atol=1e-3)
            assert abs(gg.width - expected["width"]) < 1e-3
            assert gg.mode == (1 if expected["power"] else 0)
            assert gg.feasible == expected["feasible"]
            published.append(got)
    got_poses = np.array([[p.position.x, p.position.y, p.position.z] for p in poses.poses])
    np.testing.assert_allclose(got_poses, np.array(published), atol=1e-9)


def _slerp(q0: np.ndarray, q1: np.ndarray, t: float) -> np.ndarray:
    d = float(np.dot(q0, q1))
    if d < 0:
        q1, d = -q1, -d
    angle = np.arccos(min(d, 1.0))
    if angle < 1e-9:
        return q0
    return (np.sin((1 - t) * angle) * q0 + np.sin(t * angle) * q1) / np.sin(angle)


def _yaw(angle: float) -> np.ndarray:
    return np.array([0.0, 0.0, np.sin(angle / 2), np.cos(angle / 2)])


def test_answers_land_in_the_target_frame_through_a_moving_chain(start_node, planner_factory,
                                                                  ho3d_mini_frames):
    """base_link -> mount (static), mount -> camera (dynamic, moving between two stamps); the
    detection is stamped between them, so its transform is interpolated as tf2 does."""
    from grasp_harness.geometry import quaternion_to_matrix
    from grasp_harness.planner import transform
    from tf2_msgs.msg import TFMessage
    frames = [ho3d_mini_frames[20]]
    t0, t1 = 20_000_000_000, 20_200_000_000
    stamp = 20_050_000_000  # a quarter of the way from t0 to t1
    static_t, static_q = np.array([0.1, 0.0, 0.5]), _yaw(0.3)
    moving = {t0: (np.array([0.0, 0.2, 0.0]), _yaw(0.0)), t1: (np.array([0.04, 0.2, 0.08]), _yaw(0.4))}

    # the same detection answered in its own frame, by a node without target_frame
    node, planner = _connect(start_node, planner_factory, {})
    plain = _publish_until_answered(planner, _detections(frames, stamp), stamp)
    assert plain is not None, node.log_text()
    planner.close()
    assert node.stop() == 0

    node, planner = _connect(start_node, planner_factory, {"target_frame": "base_link"})
    from grasp_harness.env import wait_until
    assert wait_until(lambda: planner.tf_pub.get_subscription_count() > 0
                      and planner.tf_static_pub.get_subscription_count() > 0, CONNECT_TIMEOUT_S), \
        "the node never subscribed /tf and /tf_static"
    # RustDDS matches a Fast DDS writer a little after Fast DDS matched its reader, and samples
    # sent in between are not delivered: publish as a tf2 broadcaster does, repeatedly
    static = TFMessage(transforms=[transform("base_link", "mount", 0, static_t, static_q)])
    dynamic = TFMessage(transforms=[transform("mount", "camera", t, *moving[t]) for t in (t0, t1)])
    for _ in range(20):
        planner.tf_static_pub.publish(static)
        planner.tf_pub.publish(dynamic)
        time.sleep(0.1)
    moved = _publish_until_answered(planner, _detections(frames, stamp), stamp)
    assert moved is not None, node.log_text()
    assert moved.header.frame_id == "base_link"

    ratio = (stamp - t0) / (t1 - t0)
    trans = (1 - ratio) * moving[t0][0] + ratio * moving[t1][0]
    rot = quaternion_to_matrix(_slerp(moving[t0][1], moving[t1][1], ratio))
    static_rot = quaternion_to_matrix(static_q)
    to_base = lambda p: static_rot @ (rot @ p + trans) + static_t  # noqa: E731
    before, after = _joints(plain.objects[0]), _joints(moved.objects[0])
    assert before.keys() == after.keys()
    for index, joints in before.items():
        expected = np.array([to_base(p) for p in joints])
        np.testing.assert_allclose(after[index], expected, atol=1e-6)


def test_a_missing_transform_is_counted_and_named(start_node, planner_factory, ho3d_mini_frames):
    node, planner = _connect(start_node, planner_factory, {"target_frame": "base_link",
                                                           "transform_timeout": 0.1,
                                                           "stats_period": 0.5})
    stamp = 30_000_000_000
    assert _publish_until_answered(planner, _detections(ho3d_mini_frames[:1], stamp), stamp) is None
    from grasp_harness.env import wait_until
    assert wait_until(lambda: "no_transform" in node.log_text(20000), 5.0), node.log_text()
    log = node.log_text(20000)
    warning = next(line for line in log.splitlines() if "base_link" in line and "camera" in line)
    assert "transform" in warning
    assert node.alive()


def test_the_service_answers_a_good_request_and_refuses_a_bad_one(start_node, planner_factory, ho3d_mini_frames):
    """From rclpy (Fast DDS), one detection and one grasp: an answer of one datagram (larger ones:
    test_node_service_sizes.py)."""
    from grasp_pose_msgs.srv import GenerateGrasps
    frames = [ho3d_mini_frames[30]]
    node, planner = _connect(start_node, planner_factory, {"num_samples": 1})
    assert planner.service.wait_for_service(timeout_sec=CONNECT_TIMEOUT_S), "no generate_grasps service"
    # rclpy sees the service once its request writer matched the node's reader; the node's response
    # writer matches rclpy's reader a little later, and a response sent before that is lost
    time.sleep(2.0)
    stamp = 40_000_000_000
    request = GenerateGrasps.Request(detections=_detections(frames, stamp), num_samples=0)
    response = planner.call(request, ANSWER_TIMEOUT_S)
    assert response is not None and response.success, response and response.message
    assert [o.detection_id for o in response.grasps.objects] == ["det0"]
    assert [len(o.grasps) for o in response.grasps.objects] == [1]

    # the topic gives the same answer for the same detections (latents from seed, stamp, index)
    topic = _publish_until_answered(planner, _detections(frames, stamp), stamp)
    assert topic is not None
    for a, b in zip(response.grasps.objects, topic.objects):
        assert [g.sample_index for g in a.grasps] == [g.sample_index for g in b.grasps]
        for index, joints in _joints(a).items():
            np.testing.assert_array_equal(joints, _joints(b)[index])

    # a request's own seed changes the grasp; the same seed again gives it again
    seeded = GenerateGrasps.Request(detections=_detections(frames, stamp), use_seed=True, seed=99)
    first, second = planner.call(seeded, ANSWER_TIMEOUT_S), planner.call(seeded, ANSWER_TIMEOUT_S)
    assert first is not None and second is not None and first.success and second.success
    np.testing.assert_array_equal(_joints(first.grasps.objects[0])[0], _joints(second.grasps.objects[0])[0])
    assert not np.array_equal(_joints(first.grasps.objects[0])[0], _joints(response.grasps.objects[0])[0])

    bad = GenerateGrasps.Request(detections=_detections(frames, stamp), num_samples=1_000_000)
    refused = planner.call(bad, ANSWER_TIMEOUT_S)
    assert refused is not None and not refused.success
    assert "num_samples" in refused.message
    # and the node goes on serving
    again = planner.call(request, ANSWER_TIMEOUT_S)
    assert again is not None and again.success
    assert node.alive()


def test_several_rclpy_clients_call_the_service_at_once(start_node, planner_factory, ros_context, ho3d_mini_frames):
    """Three clients, each with requests of its own seeds, all in flight together: every response
    comes to the client that asked, and equals the response to the same request asked alone."""
    from concurrent.futures import ThreadPoolExecutor
    from grasp_harness.planner import PlannerClient
    from grasp_pose_msgs.srv import GenerateGrasps
    frames = [ho3d_mini_frames[31]]
    node, first = _connect(start_node, planner_factory, {"num_samples": 1})
    clients = [first] + [PlannerClient(ros_context, node_name=f"planner_client_{i}") for i in (1, 2)]
    try:
        for c in clients:
            assert c.service.wait_for_service(timeout_sec=CONNECT_TIMEOUT_S), "no generate_grasps service"
        time.sleep(2.0)  # each client's response reader is matched a little after its request writer

        def request(seed: int) -> GenerateGrasps.Request:
            return GenerateGrasps.Request(detections=_detections(frames, 42_000_000_000), use_seed=True, seed=seed)

        alone = {seed: first.call(request(seed), ANSWER_TIMEOUT_S) for seed in range(6)}
        assert all(r is not None and r.success for r in alone.values()), "a request asked alone got no answer"

        def ask(index: int) -> list[tuple[int, object]]:
            seeds = [index, index + 3, index, index + 3]  # client i asks seeds i and i + 3, twice each
            return [(seed, clients[index].call(request(seed), ANSWER_TIMEOUT_S)) for seed in seeds]

        with ThreadPoolExecutor(len(clients)) as pool:
            answers = [a for per_client in pool.map(ask, range(3)) for a in per_client]
        assert len(answers) == 12
        for seed, response in answers:
            assert response is not None and response.success, f"seed {seed}: no answer"
            np.testing.assert_array_equal(_joints(response.grasps.objects[0])[0], _joints(alone[seed].grasps.objects[0])[0])
        assert node.alive()
    finally:
        for c in clients[1:]:
            c.close()


def test_the_service_round_trip_probe_times_every_call(ho3d_mini_frames):
    """grasp-rclpy-compare's service probe (its own node and client): every timed call answered with
    success, so its p50 and p99 are of real round trips."""
    from grasp_harness.rclpy_compare import service_round_trip
    figures = service_round_trip(ho3d_mini_frames[:5], calls=8, k=1, timeout_s=ANSWER_TIMEOUT_S)
    assert figures["failed"] == 0 and figures["answered"] == 8, figures
    assert 0.0 < figures["latency_ms_p50"] <= figures["latency_ms_p99"] < 1000.0 * ANSWER_TIMEOUT_S, figures


@pytest.mark.parametrize("answers", ["gripper_poses", "hands_raw"])
def test_the_probe_of_poses_and_raw_hands_times_every_pair(ho3d_mini_frames, answers):
    """grasp-rclpy-compare's clients that take grasp/gripper_poses alone, or the hands' bytes read
    into numpy: every pair answered with K grasps of its own stamp and frame, so their latencies
    are of real answers."""
    from grasp_harness.rclpy_compare import probe_answers
    from grasp_harness.replay import NodeSettings, connected_client
    settings = NodeSettings(client_name=f"probe_{answers}", client_answers=answers)
    with connected_client(settings, K, "opengl") as (client, node):
        figures = probe_answers(client, ho3d_mini_frames[:5], 8, K, ANSWER_TIMEOUT_S)
        # expecting K + 1 grasps, the same answers are malformed, not answered
        wrong = probe_answers(client, ho3d_mini_frames[:5], 3, K + 1, ANSWER_TIMEOUT_S)
        assert node.alive() and client.unreadable == 0
    assert (figures["answered"], figures["missing"], figures["malformed"]) == (8, 0, 0), figures
    assert len(figures["latencies_ms"]) == 8
    assert 0.0 < figures["latency_ms_p50"] <= figures["latency_ms_p99"] < 1000.0 * ANSWER_TIMEOUT_S, figures
    assert (wrong["answered"], wrong["missing"], wrong["malformed"]) == (0, 0, 3), wrong


def test_a_fragmented_service_response_reaches_rclpy(start_node, planner_factory, ho3d_mini_frames):
    """Three detections of K grasps: a response of several datagrams of the host's interface, which
    RustDDS sends in DATA_FRAG submessages (third_party/patches/rustdds/0001)."""
    from grasp_pose_msgs.srv import GenerateGrasps
    node, planner = _connect(start_node, planner_factory, {})
    assert planner.service.wait_for_service(timeout_sec=CONNECT_TIMEOUT_S), "no generate_grasps service"
    time.sleep(2.0)  # the node's response writer matches rclpy's reader after the request side
    request = GenerateGrasps.Request(detections=_detections(ho3d_mini_frames[30:33], 41_000_000_000), num_samples=0)
    response = planner.call(request, ANSWER_TIMEOUT_S)
    assert node.alive()
    assert response is not None, "the response never reached the rclpy client"
    assert response.success and [len(o.grasps) for o in response.grasps.objects] == [K, K, K]


README_SNIPPET_MARKER = "<!-- run by tests/python/test_node_planner.py::test_the_readme_service_snippet_picks_the_best_feasible_grasp -->"
SNIPPET_DRIVER = '''
# --- the test's driver: the detections from argv[1] (CDR), the grasp picked to stdout as JSON
import json, sys
from pathlib import Path
from rclpy.serialization import deserialize_message
from vision_msgs.msg import Detection3DArray
detections = deserialize_message(Path(sys.argv[1]).read_bytes(), Detection3DArray)
# as a planner would: the same client asks again when its first call, made while the node was
# still discovering it, went unanswered
for _ in range(3):
    picked = best_gripper_grasp(detections, target_frame="")
    if picked is not None:
        break
print(json.dumps(None if picked is None else {
    "width": picked.width,
    "position": [picked.pose.position.x, picked.pose.position.y, picked.pose.position.z],
    "orientation": [picked.pose.orientation.x, picked.pose.orientation.y, picked.pose.orientation.z,
                    picked.pose.orientation.w]}))
node.destroy_node()
rclpy.shutdown()
'''


def _readme_service_snippet() -> str:
    """The Python block that follows the marker in the README."""
    from grasp_harness.env import REPO
    text = (REPO / "README.md").read_text()
    assert README_SNIPPET_MARKER in text, "the README lost its service snippet (or its marker)"
    after = text.split(README_SNIPPET_MARKER, 1)[1]
    assert after.lstrip().startswith("```python"), "the marker is not followed by a Python block"
    return after.split("```python", 1)[1].split("```", 1)[0]


def test_the_readme_service_snippet_picks_the_best_feasible_grasp(start_node, planner_factory, domain_id,
                                                                  tmp_path, ho3d_mini_frames):
    """The README's rclpy service snippet, run as written in a process of its own, picks the
    highest-scoring feasible gripper grasp of the answer the node gives the same detections on the
    topic (four detections of 16 grasps: a response of many fragments)."""
    import json
    import subprocess
    import sys
    from rclpy.serialization import serialize_message
    node, planner = _connect(start_node, planner_factory, {"num_samples": 16})
    stamp = 43_000_000_000
    detections = _detections([ho3d_mini_frames[i] for i in (5, 95, 185, 265)], stamp)
    expected = _publish_until_answered(planner, detections, stamp)
    assert expected is not None, node.log_text()
    feasible = [g for o in expected.objects for g in o.grasps if g.gripper.feasible]
    assert feasible, "no feasible grasp to pick: choose other frames"
    best = max(feasible, key=lambda g: g.score).gripper
    script, detections_file = tmp_path / "snippet.py", tmp_path / "detections.cdr"
    script.write_text(_readme_service_snippet() + SNIPPET_DRIVER)
    detections_file.write_bytes(serialize_message(detections))
    import os
    env = {**os.environ, "ROS_DOMAIN_ID": str(domain_id)}
    # the snippet waits 2 s for its answer; a client that has just appeared may need a second call
    # (the driver makes up to three) while the node's RustDDS matches it, and under load another
    # process
    for _ in range(3):
        done = subprocess.run([sys.executable, str(script), str(detections_file)], env=env,
                              capture_output=True, text=True, timeout=CONNECT_TIMEOUT_S)
        assert done.returncode == 0, done.stderr
        picked = json.loads(done.stdout.strip().splitlines()[-1])
        if picked is not None:
            break
    assert picked is not None, "the snippet got no answer"
    assert node.alive()
    assert picked["width"] == best.width
    assert picked["position"] == [best.pose.position.x, best.pose.position.y, best.pose.position.z]
    assert picked["orientation"] == [best.pose.orientation.x, best.pose.orientation.y,
                                     best.pose.orientation.z, best.pose.orientation.w]
