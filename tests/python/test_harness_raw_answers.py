"""grasp_harness.raw_answers: the node's answers read from their CDR bytes into numpy, checked
field by field against rclpy's own deserialisation of the same bytes."""

from __future__ import annotations

import numpy as np
import pytest


def _random_grasp(rng, index: int):
    from grasp_pose_msgs.msg import GraspQuality, GripperGrasp, HandGrasp
    from geometry_msgs.msg import Point, Pose, Vector3

    def pose() -> Pose:
        p = Pose()
        p.position.x, p.position.y, p.position.z = (float(v) for v in rng.normal(size=3))
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(v) for v in rng.normal(size=4))
        return p

    grasp = HandGrasp(sample_index=index, score=float(rng.uniform()),
                      mano_pose=rng.normal(size=48).astype(np.float32),
                      mano_betas=rng.normal(size=10).astype(np.float32),
                      mano_trans=Vector3(x=float(rng.normal()), y=float(rng.normal()), z=float(rng.normal())))
    grasp.joints = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in rng.normal(size=(21, 3))]
    grasp.quality = GraspQuality(penetration_depth=float(rng.uniform()),
                                 fingertip_contact=[bool(b) for b in rng.integers(0, 2, size=5)],
                                 thumb_opposed=bool(rng.integers(0, 2)), anatomical=int(rng.integers(0, 3)))
    grasp.gripper = GripperGrasp(pose=pose(), pregrasp_pose=pose(), width=float(rng.uniform()),
                                 mode=int(rng.integers(0, 2)), feasible=bool(rng.integers(0, 2)),
                                 approach=Vector3(x=float(rng.normal()), y=1.0, z=-2.0))
    return grasp


def _answer(k: int, seed: int, object_name: str = "006_mustard_bottle"):
    from grasp_pose_msgs.msg import HandGraspArray
    rng = np.random.default_rng(seed)
    msg = HandGraspArray(detection_id="det7", object_name=object_name, model_id="model-ß", requested=k + 3,
                         message="3 grasps below min_score")
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1234, 567_000_089
    msg.header.frame_id = "base_link"
    msg.grasps = [_random_grasp(rng, i) for i in range(k)]
    return msg


def _assert_same(view, msg) -> None:
    """Every field of the numpy view equals rclpy's object of the same message."""
    assert view.stamp_ns == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
    assert (view.frame_id, view.detection_id, view.object_name, view.model_id, view.requested, view.message) == \
        (msg.header.frame_id, msg.detection_id, msg.object_name, msg.model_id, msg.requested, msg.message)
    g = view.grasps
    assert g.shape == (len(msg.grasps),)

    def xyz(v):
        return [v.x, v.y, v.z]

    def xyzw(q):
        return [q.x, q.y, q.z, q.w]
    for i, m in enumerate(msg.grasps):
        np.testing.assert_array_equal(g["joints"][i], [xyz(p) for p in m.joints])
        np.testing.assert_array_equal(g["mano_pose"][i], m.mano_pose)
        np.testing.assert_array_equal(g["mano_trans"][i], xyz(m.mano_trans))
        np.testing.assert_array_equal(g["mano_betas"][i], m.mano_betas)
        assert (g["sample_index"][i], g["score"][i]) == (m.sample_index, np.float32(m.score))
        q = g["quality"][i]
        assert q["penetration_depth"] == np.float32(m.quality.penetration_depth)
        assert q["fingertip_contact"].tolist() == list(m.quality.fingertip_contact)
        assert (bool(q["thumb_opposed"]), int(q["anatomical"])) == (m.quality.thumb_opposed, m.quality.anatomical)
        r = g["gripper"][i]
        for name in ("pose", "pregrasp_pose"):
            np.testing.assert_array_equal(r[name]["position"], xyz(getattr(m.gripper, name).position))
            np.testing.assert_array_equal(r[name]["orientation"], xyzw(getattr(m.gripper, name).orientation))
        np.testing.assert_array_equal(r["approach"], xyz(m.gripper.approach))
        assert (r["width"], int(r["mode"]), bool(r["feasible"])) == (m.gripper.width, m.gripper.mode, m.gripper.feasible)


@pytest.mark.parametrize("k", [0, 1, 2, 16])
def test_a_hand_grasp_array_reads_as_rclpy_reads_it(k):
    from grasp_harness.raw_answers import read_hand_grasp_array
    from grasp_pose_msgs.msg import HandGraspArray
    from rclpy.serialization import deserialize_message, serialize_message
    data = serialize_message(_answer(k, seed=k))
    _assert_same(read_hand_grasp_array(data), deserialize_message(data, HandGraspArray))


def test_the_grasps_are_a_view_of_the_bytes_not_a_copy():
    from grasp_harness.raw_answers import read_hand_grasp_array
    from rclpy.serialization import serialize_message
    view = read_hand_grasp_array(serialize_message(_answer(4, seed=1)))
    assert view.grasps.base is not None and not view.grasps.flags.writeable


def test_detection_grasps_read_object_by_object():
    """Objects whose names have lengths of every remainder mod 8, so that each one's grasps start
    after a different padding."""
    from grasp_harness.raw_answers import read_detection_grasps
    from grasp_pose_msgs.msg import DetectionGrasps
    from rclpy.serialization import deserialize_message, serialize_message
    msg = DetectionGrasps(model_id="m", skipped=2)
    msg.header.frame_id = "camera"
    msg.objects = [_answer(k, seed=10 + n, object_name="o" * n) for n, k in enumerate([3, 0, 1, 2, 5, 1, 4, 2])]
    data = serialize_message(msg)
    view = read_detection_grasps(data)
    back = deserialize_message(data, DetectionGrasps)
    assert (view.frame_id, view.model_id, view.skipped, len(view.objects)) == ("camera", "m", 2, 8)
    for got, want in zip(view.objects, back.objects):
        _assert_same(got, want)


def test_bytes_that_are_no_answer_are_refused_saying_where():
    from grasp_harness.raw_answers import read_detection_grasps, read_hand_grasp_array
    from rclpy.serialization import serialize_message
    data = serialize_message(_answer(3, seed=2))
    with pytest.raises(ValueError, match=r"HandGraspArray: grasps \(3 grasps\) needs bytes"):
        read_hand_grasp_array(data[:1500])
    with pytest.raises(ValueError, match="detection_id's length needs bytes 24..28 of the body, which has 26"):
        read_hand_grasp_array(data[:30])
    with pytest.raises(ValueError, match="little-endian plain CDR"):
        read_hand_grasp_array(b"\x00\x00\x00\x00" + data[4:])
    with pytest.raises(ValueError, match=r"DetectionGrasps: .*objects\[0\]"):
        read_detection_grasps(data)  # a HandGraspArray is not a DetectionGrasps: its strings do not line up


def test_every_truncation_and_random_corruption_gives_a_value_error_or_an_answer():
    """What a planner's callback may meet: bytes cut anywhere (each a ValueError: every message
    ends in a field that the cut leaves incomplete), and bytes overwritten at random (a ValueError
    or a reading, never another exception)."""
    from grasp_harness.raw_answers import read_detection_grasps, read_hand_grasp_array
    from grasp_pose_msgs.msg import DetectionGrasps
    from rclpy.serialization import serialize_message
    hands = serialize_message(_answer(2, seed=3))
    detections = DetectionGrasps(model_id="m", objects=[_answer(1, seed=4), _answer(2, seed=5, object_name="box")])
    cases = [(read_hand_grasp_array, hands), (read_detection_grasps, serialize_message(detections))]
    rng = np.random.default_rng(6)
    for read, data in cases:
        for n in range(len(data)):
            with pytest.raises(ValueError):
                read(data[:n])
        variants = []
        for _ in range(300):
            corrupt = bytearray(data)
            for at in rng.integers(0, len(data), size=rng.integers(1, 8)):
                corrupt[at] = int(rng.integers(0, 256))
            variants.append(bytes(corrupt))
        for variant in variants:
            try:
                read(variant)
            except ValueError:
                pass


def test_the_readme_snippet_plans_with_the_best_grasp():
    """tests/harness/README.md's raw_answers snippet, run as written (with a stand-in node that
    hands its callback the bytes of an answer): it subscribes raw to grasp/hands and plans with the
    highest-scoring grasp's joints and gripper position."""
    import textwrap
    from pathlib import Path
    from grasp_pose_msgs.msg import HandGraspArray
    from rclpy.serialization import serialize_message
    readme = (Path(__file__).resolve().parents[1] / "harness" / "README.md").read_text().splitlines()
    start = next(i for i, line in enumerate(readme) if "test_the_readme_snippet_plans_with_the_best_grasp" in line) + 2
    end = next(i for i in range(start, len(readme)) if "raw=True)" in readme[i]) + 1
    snippet = textwrap.dedent("\n".join(readme[start:end]))

    class StandInNode:
        def create_subscription(self, msg_type, topic, callback, depth, raw=False):
            self.subscribed = (msg_type, topic, depth, raw)
            self.callback = callback

    node, planned = StandInNode(), []
    exec(snippet, {"node": node, "plan": lambda joints, position: planned.append((joints, position))})
    assert node.subscribed == (HandGraspArray, "/grasp/hands", 10, True)
    msg = _answer(16, seed=8)
    node.callback(serialize_message(msg))
    best = max(msg.grasps, key=lambda g: g.score)
    [(joints, position)] = planned
    np.testing.assert_array_equal(joints, [[p.x, p.y, p.z] for p in best.joints])
    pose = best.gripper.pose.position
    np.testing.assert_array_equal(position, [pose.x, pose.y, pose.z])


def test_the_comparison_prints_how_much_later_rclpy_objects_came_than_raw_reads():
    """grasp-rclpy-compare's figure of rclpy's conversion as a client meets it: a node's p50 taking
    objects less its p50 reading raw, only for nodes measured both ways."""
    from grasp_harness.rclpy_compare import ANCHOR, ANCHOR_RAW, OURS, OURS_RAW, objects_over_raw
    p50 = lambda ms: {"latency_ms_p50": ms}  # noqa: E731
    pooled = {OURS: p50(4.25), OURS_RAW: p50(1.0), ANCHOR: p50(9.0), ANCHOR_RAW: p50(3.5)}
    assert objects_over_raw(pooled) == {OURS: 3.25, ANCHOR: 5.5}
    assert objects_over_raw({OURS: p50(4.0), ANCHOR: p50(9.0), ANCHOR_RAW: p50(None)}) == {}
