"""grasp_pose_msgs as built by setup_env.sh: field layout, rclpy typesupport, pub/sub of the custom
types, and agreement of rosbags (bags) with rosidl (wire) on definitions, hashes and CDR bytes."""

from __future__ import annotations

import time

import numpy as np
import pytest

from conftest import installed_type_hashes

# The interface as the task and the Rust node's CDR order define it: (field, rosidl type).
EXPECTED_FIELDS = {
    "ObjectBox": [("header", "std_msgs/Header"), ("object_name", "string"),
                  ("corners", "geometry_msgs/Point[8]")],
    "HandGrasp": [("joints", "geometry_msgs/Point[21]"), ("mano_pose", "float[48]"),
                  ("mano_trans", "geometry_msgs/Vector3"), ("mano_betas", "float[10]"),
                  ("sample_index", "uint32"), ("score", "float"),
                  ("quality", "grasp_pose_msgs/GraspQuality"), ("gripper", "grasp_pose_msgs/GripperGrasp")],
    "HandGraspArray": [("header", "std_msgs/Header"), ("detection_id", "string"), ("object_name", "string"),
                       ("model_id", "string"), ("grasps", "sequence<grasp_pose_msgs/HandGrasp>"),
                       ("requested", "uint32"), ("message", "string")],
    "GraspQuality": [("penetration_depth", "float"), ("fingertip_contact", "boolean[5]"),
                     ("thumb_opposed", "boolean"), ("anatomical", "uint8")],
    "GripperGrasp": [("pose", "geometry_msgs/Pose"), ("pregrasp_pose", "geometry_msgs/Pose"),
                     ("approach", "geometry_msgs/Vector3"), ("width", "double"), ("mode", "uint8"),
                     ("feasible", "boolean")],
    "DetectionGrasps": [("header", "std_msgs/Header"), ("model_id", "string"),
                        ("objects", "sequence<grasp_pose_msgs/HandGraspArray>"), ("skipped", "uint32")],
}


def _sample_array():
    from geometry_msgs.msg import Point
    from grasp_pose_msgs.msg import HandGrasp, HandGraspArray
    msg = HandGraspArray()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1234, 567_890_123
    msg.header.frame_id = "ho3d_camera"
    msg.object_name = "003_cracker_box"
    msg.model_id = "cvae_02_3-test"
    rng = np.random.default_rng(3)
    for s in range(3):
        g = HandGrasp(sample_index=s)
        g.joints = [Point(x=float(a), y=float(b), z=float(c)) for a, b, c in rng.normal(size=(21, 3))]
        g.mano_pose = rng.normal(size=48).astype(np.float32)
        g.mano_trans.x, g.mano_trans.y, g.mano_trans.z = 0.1, -0.2, -0.6
        g.mano_betas = rng.normal(size=10).astype(np.float32)
        msg.grasps.append(g)
    return msg


@pytest.mark.parametrize("name", sorted(EXPECTED_FIELDS))
def test_fields_are_in_the_order_and_types_the_node_serialises(ros_available, name):
    import grasp_pose_msgs.msg as m
    fields = list(getattr(m, name).get_fields_and_field_types().items())
    assert fields == EXPECTED_FIELDS[name]


def test_custom_types_have_typesupport_for_the_rmw(ros_available):
    from rclpy.type_support import check_for_type_support
    import grasp_pose_msgs.msg as m
    for t in (m.ObjectBox, m.HandGrasp, m.HandGraspArray):
        check_for_type_support(t)  # raises if the C typesupport libraries do not load


def test_custom_types_round_trip_through_dds_in_one_process(ros_context):
    import rclpy
    from grasp_pose_msgs.msg import HandGraspArray, ObjectBox
    node = rclpy.create_node("msgs_round_trip", context=ros_context)
    got = {"box": [], "hands": []}
    node.create_subscription(ObjectBox, "object/box", got["box"].append, 10)
    node.create_subscription(HandGraspArray, "grasp/hands", got["hands"].append, 10)
    box_pub = node.create_publisher(ObjectBox, "object/box", 10)
    hands_pub = node.create_publisher(HandGraspArray, "grasp/hands", 10)
    box = ObjectBox(object_name="025_mug")
    box.corners[5].z = -0.5
    sent = _sample_array()
    executor = rclpy.executors.SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    deadline = time.monotonic() + 10
    while (not got["box"] or not got["hands"]) and time.monotonic() < deadline:
        box_pub.publish(box)
        hands_pub.publish(sent)
        executor.spin_once(timeout_sec=0.1)
    executor.shutdown()
    node.destroy_node()
    assert got["box"] and got["box"][0].object_name == "025_mug" and got["box"][0].corners[5].z == -0.5
    received = got["hands"][0]
    assert received.header == sent.header and received.model_id == sent.model_id
    assert [g.sample_index for g in received.grasps] == [0, 1, 2]
    for a, b in zip(received.grasps, sent.grasps):
        assert a.joints == b.joints
        np.testing.assert_array_equal(a.mano_pose, b.mano_pose)
        np.testing.assert_array_equal(a.mano_betas, b.mano_betas)


@pytest.mark.parametrize("name", sorted(EXPECTED_FIELDS))
def test_rosbags_type_hash_equals_the_rosidl_hash(ros_available, name):
    """Bags write type_description_hash from rosbags' typestore; it must be rosidl's RIHS01."""
    from grasp_harness.bag import project_typestore
    store = project_typestore()
    expected = installed_type_hashes("grasp_pose_msgs", name)
    assert store.hash_rihs01(f"grasp_pose_msgs/msg/{name}") == expected[f"grasp_pose_msgs/msg/{name}"]


def test_rosbags_and_rclpy_read_each_others_cdr(ros_available):
    """What rosbags reads from a bag is what rclpy put on the wire, and the other way round.

    (Bytes are not compared: Fast CDR leaves alignment padding uninitialised.)
    """
    from grasp_pose_msgs.msg import HandGraspArray
    from rclpy.serialization import deserialize_message, serialize_message
    from grasp_harness.bag import project_typestore
    store = project_typestore()
    msg = _sample_array()
    decoded = store.deserialize_cdr(serialize_message(msg), "grasp_pose_msgs/msg/HandGraspArray")
    assert decoded.object_name == msg.object_name and len(decoded.grasps) == 3
    np.testing.assert_array_equal(decoded.grasps[2].mano_pose, msg.grasps[2].mano_pose)
    assert decoded.grasps[1].joints[20].y == msg.grasps[1].joints[20].y
    written = bytes(store.serialize_cdr(decoded, "grasp_pose_msgs/msg/HandGraspArray"))
    assert deserialize_message(written, HandGraspArray) == msg
