"""echo.sh (YAML of a topic, type read off the graph) and bag.sh record/play, against publishers
and subscribers of the test's own (no node needed)."""

from __future__ import annotations

import os
import subprocess
import threading
import time

import numpy as np
import pytest
import yaml

from conftest import REPO, bag_recording


class Publishing:
    """Publishes messages from make(i) on a thread until stopped."""

    def __init__(self, context, topic, msg_type, make, period_s=0.02, qos=10):
        import rclpy
        self.node = rclpy.create_node(f"pub_{abs(hash(topic)) % 10000}", context=context)
        self.pub = self.node.create_publisher(msg_type, topic, qos)
        self.make = make
        self.period_s = period_s
        self.published = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        i = 0
        while not self.stop.is_set():
            self.pub.publish(self.make(i))
            i += 1
            self.published = i
            time.sleep(self.period_s)

    def close(self):
        self.stop.set()
        self.thread.join()
        self.node.destroy_node()


def _pose(i):
    from geometry_msgs.msg import PoseStamped
    msg = PoseStamped()
    msg.header.frame_id = "ho3d_camera"
    msg.header.stamp.sec = 100 + i
    msg.pose.position.z = -0.5
    msg.pose.orientation.w = 1.0
    return msg


def _box(i):
    from grasp_pose_msgs.msg import ObjectBox
    msg = ObjectBox(object_name="011_banana")
    msg.header.stamp.sec = 100 + i
    msg.header.frame_id = "ho3d_camera"
    for c, corner in enumerate(msg.corners):
        corner.x, corner.y, corner.z = 0.01 * c, -0.01 * c, -0.5
    return msg


def _hands(i):
    from grasp_pose_msgs.msg import HandGrasp, HandGraspArray
    msg = HandGraspArray(object_name="011_banana", model_id="test")
    msg.header.stamp.sec = 100 + i
    msg.grasps = [HandGrasp(sample_index=s, mano_pose=np.full(48, 0.5, dtype=np.float32))
                  for s in range(2)]
    return msg


def _run_script(args, domain_id, timeout=60):
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    return subprocess.run([str(REPO / "launch_scripts" / args[0]), *args[1:]], env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_echo_prints_yaml_with_the_type_found_on_the_graph(ros_context, domain_id):
    from geometry_msgs.msg import PoseStamped
    pub = Publishing(ros_context, "/object/pose", PoseStamped, _pose)
    try:
        proc = _run_script(["echo.sh", "object/pose", "--count", "2"], domain_id)
    finally:
        pub.close()
    assert proc.returncode == 0, proc.stderr
    docs = [d for d in proc.stdout.split("---\n") if d.strip()]
    assert len(docs) == 2
    first = yaml.safe_load(docs[0])
    assert list(first) == ["header", "pose"]  # declaration order, as ros2 topic echo
    assert first["header"]["frame_id"] == "ho3d_camera" and first["header"]["stamp"]["sec"] >= 100
    assert first["pose"]["position"] == {"x": 0.0, "y": 0.0, "z": -0.5}
    assert first["pose"]["orientation"]["w"] == 1.0


def test_echo_of_the_custom_array_type(ros_context, domain_id):
    from grasp_pose_msgs.msg import HandGraspArray
    pub = Publishing(ros_context, "/grasp/hands", HandGraspArray, _hands)
    try:
        proc = _run_script(["echo.sh", "/grasp/hands", "--count", "1"], domain_id)
    finally:
        pub.close()
    assert proc.returncode == 0, proc.stderr
    msg = yaml.safe_load(proc.stdout.split("---\n")[0])
    assert msg["object_name"] == "011_banana" and len(msg["grasps"]) == 2
    assert msg["grasps"][1]["sample_index"] == 1 and msg["grasps"][0]["mano_pose"] == [0.5] * 48
    assert len(msg["grasps"][0]["joints"]) == 21


def test_echo_of_an_absent_topic_fails_clearly(domain_id, ros_available):
    proc = _run_script(["echo.sh", "/nobody/here", "--count", "1", "--timeout", "1"], domain_id)
    assert proc.returncode == 1 and "did not appear on the graph" in proc.stderr


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_record_writes_a_rosbag2_bag_of_the_nodes_topics(ros_context, domain_id, tmp_path, storage):
    from geometry_msgs.msg import PoseStamped
    from grasp_pose_msgs.msg import HandGraspArray, ObjectBox
    from grasp_harness.bag import read_messages
    from rclpy.serialization import deserialize_message
    bag_dir = tmp_path / "bag"
    pubs = [Publishing(ros_context, "/object/pose", PoseStamped, _pose),
            Publishing(ros_context, "/object/box", ObjectBox, _box),
            Publishing(ros_context, "/grasp/hands", HandGraspArray, _hands)]
    from grasp_harness.env import wait_until
    try:
        with bag_recording(bag_dir, domain_id, "--storage", storage) as bag:
            # until the recorder subscribed to all three, then 20 more messages each; Ctrl-C stops it
            assert wait_until(lambda: all(p.pub.get_subscription_count() > 0 for p in pubs), 60)
            marks = [p.published for p in pubs]
            assert wait_until(lambda: all(p.published >= m + 20 for p, m in zip(pubs, marks)), 30)
    finally:
        for p in pubs:
            p.close()
    meta = bag["meta"]
    assert meta["version"] == 9 and meta["storage_identifier"] == storage
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert set(topics) == {"/object/pose", "/object/box", "/grasp/hands"}
    assert topics["/object/box"]["topic_metadata"]["type"] == "grasp_pose_msgs/msg/ObjectBox"
    for t in topics.values():
        assert t["message_count"] > 10
        assert t["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
        offered = t["topic_metadata"]["offered_qos_profiles"]
        assert offered and offered[0]["reliability"] == "reliable"
        assert offered[0]["durability"] == "volatile"
    assert meta["message_count"] == sum(t["message_count"] for t in topics.values())
    messages = read_messages(bag_dir)
    assert len(messages) == meta["message_count"]
    boxes = [deserialize_message(m.data, ObjectBox) for m in messages if m.topic == "/object/box"]
    assert boxes[0].object_name == "011_banana" and boxes[0].corners[7].x == pytest.approx(0.07)
    secs = [b.header.stamp.sec for b in boxes]
    assert secs == sorted(secs)
    assert [m.timestamp_ns for m in messages] == sorted(m.timestamp_ns for m in messages)


def test_play_publishes_the_recorded_inputs(ros_context, domain_id, tmp_path):
    """A bag written here is played by bag.sh play into this test's subscribers."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from grasp_pose_msgs.msg import ObjectBox
    from rclpy.serialization import serialize_message
    from grasp_harness.bag import BagWriter
    from grasp_harness.env import wait_until
    bag_dir = tmp_path / "bag"
    writer = BagWriter(bag_dir, "sqlite3")
    writer.add_topic("/object/pose", "geometry_msgs/msg/PoseStamped", [])
    writer.add_topic("/object/box", "grasp_pose_msgs/msg/ObjectBox", [])
    for i in range(20):
        writer.write("/object/pose", 1_000_000_000 + i * 10_000_000, serialize_message(_pose(i)))
        writer.write("/object/box", 1_000_000_001 + i * 10_000_000, serialize_message(_box(i)))
    writer.close()

    node = rclpy.create_node("play_sink", context=ros_context)
    got = {"pose": [], "box": []}
    node.create_subscription(PoseStamped, "/object/pose", got["pose"].append, 100)
    node.create_subscription(ObjectBox, "/object/box", got["box"].append, 100)
    executor = rclpy.executors.SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    stop = threading.Event()
    spinner = threading.Thread(target=lambda: [executor.spin_once(timeout_sec=0.05)
                                               for _ in iter(stop.is_set, True)], daemon=True)
    spinner.start()
    try:
        proc = _run_script(["bag.sh", "play", str(bag_dir), "--recorded-timing"], domain_id)
        assert proc.returncode == 0, proc.stderr
        assert wait_until(lambda: len(got["pose"]) == 20 and len(got["box"]) == 20, 10)
    finally:
        stop.set()
        spinner.join()
        executor.shutdown()
        node.destroy_node()
    assert [p.header.stamp.sec for p in got["pose"]] == list(range(100, 120))
    assert got["box"][3] == _box(3)


def test_play_of_a_bag_without_inputs_fails_clearly(tmp_path, domain_id, ros_available):
    from rclpy.serialization import serialize_message
    from grasp_harness.bag import BagWriter
    writer = BagWriter(tmp_path / "bag", "mcap")
    writer.add_topic("/grasp/hands", "grasp_pose_msgs/msg/HandGraspArray", [])
    writer.write("/grasp/hands", 5, serialize_message(_hands(0)))
    writer.close()
    proc = _run_script(["bag.sh", "play", str(tmp_path / "bag")], domain_id)
    assert proc.returncode == 1 and "no object/pose or object/box messages" in proc.stderr
