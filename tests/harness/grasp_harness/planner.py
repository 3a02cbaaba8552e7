"""What a planner does with the node: detections in, TF, the generate_grasps service, gripper grasps
out; and the gripper formula of the README computed independently of the node, in numpy."""

from __future__ import annotations

import threading

import numpy as np
import rclpy
from geometry_msgs.msg import PoseArray, TransformStamped
from grasp_pose_msgs.msg import DetectionGrasps
from grasp_pose_msgs.srv import GenerateGrasps
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from tf2_msgs.msg import TFMessage
from vision_msgs.msg import Detection3D, Detection3DArray, ObjectHypothesisWithPose

from .geometry import axis_angle_to_matrix, axis_angle_to_quaternion, points_to_convention, \
    quaternion_to_convention
from .ho3d import Frame
from .messages import ns_to_stamp, stamp_to_ns
from .spinning import BackgroundSpin

DETECTIONS_TOPIC = "object/detections"
DETECTION_GRASPS_TOPIC = "grasp/detection_grasps"
GRIPPER_POSES_TOPIC = "grasp/gripper_poses"
SERVICE = "grasp_pose_gen/generate_grasps"

# tf2_ros's QoS: /tf reliable volatile, /tf_static reliable transient-local with depth 1
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
TF_STATIC_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)

TIPS = (16, 17, 18, 19, 20)  # thumb, index, middle, ring, little


def detection_from_frame(frame: Frame, detection_id: str, convention: str, class_id: str | None = None) -> Detection3D:
    """The Detection3D a perception stack would publish for an HO-3D frame's object: the box
    centre (mean of the corners), the object's rotation, and the box's extents along its axes."""
    rot = axis_angle_to_matrix(frame.obj_rot)
    centre = frame.obj_corners.mean(axis=0)
    local = (frame.obj_corners - centre) @ rot  # corners in the object's axes
    size = local.max(axis=0) - local.min(axis=0)
    d = Detection3D()
    d.id = detection_id
    cx, cy, cz = points_to_convention(centre, convention)
    p = d.bbox.center.position
    p.x, p.y, p.z = float(cx), float(cy), float(cz)
    qx, qy, qz, qw = quaternion_to_convention(axis_angle_to_quaternion(frame.obj_rot), convention)
    o = d.bbox.center.orientation
    o.x, o.y, o.z, o.w = float(qx), float(qy), float(qz), float(qw)
    d.bbox.size.x, d.bbox.size.y, d.bbox.size.z = (float(s) for s in size)
    if class_id is not None:
        h = ObjectHypothesisWithPose()
        h.hypothesis.class_id = class_id
        h.hypothesis.score = 0.9
        d.results = [h]
    return d


def detection_array(detections: list[Detection3D], stamp_ns: int, frame_id: str) -> Detection3DArray:
    msg = Detection3DArray()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    for d in detections:
        d.header = msg.header
    msg.detections = detections
    return msg


def frames_detection_array(frames: list[Frame], stamp_ns: int, frame_id: str = "camera",
                           convention: str = "opengl") -> Detection3DArray:
    """One detection per frame's object (ids det0, det1, ...; class id the object's name), as the
    array a perception stack would publish at `stamp_ns`."""
    dets = [detection_from_frame(f, f"det{i}", convention, class_id=f.obj_name) for i, f in enumerate(frames)]
    return detection_array(dets, stamp_ns, frame_id)


def transform(parent: str, child: str, stamp_ns: int, translation, quaternion_xyzw) -> TransformStamped:
    t = TransformStamped()
    t.header.stamp = ns_to_stamp(stamp_ns)
    t.header.frame_id = parent
    t.child_frame_id = child
    tr = t.transform.translation
    tr.x, tr.y, tr.z = (float(v) for v in translation)
    r = t.transform.rotation
    r.x, r.y, r.z, r.w = (float(v) for v in quaternion_xyzw)
    return t


class PlannerClient:
    """Publishes detections and transforms, collects detection answers and gripper poses, calls
    the service; everything under `namespace`, on an executor thread of its own."""

    def __init__(self, context, namespace: str = "", node_name: str = "planner_client"):
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.node = rclpy.create_node(node_name, namespace=namespace or "/", context=context,
                                      start_parameter_services=False)
        self.detections_pub = self.node.create_publisher(Detection3DArray, DETECTIONS_TOPIC, qos)
        self.tf_pub = self.node.create_publisher(TFMessage, "/tf", TF_QOS)
        self.tf_static_pub = self.node.create_publisher(TFMessage, "/tf_static", TF_STATIC_QOS)
        self._cond = threading.Condition()
        self.answers: dict[int, DetectionGrasps] = {}
        self.gripper_poses: dict[int, PoseArray] = {}
        self.node.create_subscription(DetectionGrasps, DETECTION_GRASPS_TOPIC, self._on_answer, qos)
        self.node.create_subscription(PoseArray, GRIPPER_POSES_TOPIC, self._on_poses, qos)
        self.service = self.node.create_client(GenerateGrasps, SERVICE)
        self._spin = BackgroundSpin(self.node, "planner_client_spin")

    def _on_answer(self, msg: DetectionGrasps) -> None:
        with self._cond:
            self.answers[stamp_to_ns(msg.header.stamp)] = msg
            self._cond.notify_all()

    def _on_poses(self, msg: PoseArray) -> None:
        with self._cond:
            self.gripper_poses[stamp_to_ns(msg.header.stamp)] = msg
            self._cond.notify_all()

    def connected(self) -> bool:
        return (self.detections_pub.get_subscription_count() > 0
                and self.node.count_publishers(DETECTION_GRASPS_TOPIC) > 0)

    def wait_for(self, store: str, stamp_ns: int, timeout_s: float):
        with self._cond:
            self._cond.wait_for(lambda: stamp_ns in getattr(self, store), timeout_s)
            return getattr(self, store).get(stamp_ns)

    def publish_until_answered(self, msg: Detection3DArray, timeout_s: float,
                               attempts: int = 3) -> DetectionGrasps | None:
        """Publishes `msg`, and again each timeout_s / attempts until its answer comes (a sample
        published before RustDDS matched the publisher is lost; the node answers a stamp sent
        again with the same grasps)."""
        stamp_ns = stamp_to_ns(msg.header.stamp)
        for _ in range(attempts):
            self.detections_pub.publish(msg)
            answer = self.wait_for("answers", stamp_ns, timeout_s / attempts)
            if answer is not None:
                return answer
        return None

    def call(self, request: GenerateGrasps.Request, timeout_s: float) -> GenerateGrasps.Response | None:
        done = threading.Event()
        future = self.service.call_async(request)
        future.add_done_callback(lambda _: done.set())
        return future.result() if done.wait(timeout_s) else None

    def close(self) -> None:
        self._spin.close()
        self.node.destroy_node()


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def gripper_from_hand(joints: np.ndarray, contact: list[bool], tcp_offset: float, pregrasp_distance: float,
                      max_width: float) -> dict:
    """The README's parallel-jaw formula for one hand (joints (21, 3) in the answer's frame):
    thumb tip against the index tip (pinch) or against the mean of two or more touching other tips
    (power); z approaches (wrist to centre, orthogonal to the closing axis), y closes towards the
    thumb, x = y cross z; the pose sits tcp_offset back from the centre along z. Degenerate hands
    (coincident tips, approach along the closing axis) are not handled: the tests' hands are not."""
    thumb = joints[TIPS[0]]
    others = [joints[t] for t, touching in zip(TIPS[1:], contact[1:]) if touching]
    power = len(others) >= 2
    opposing = np.mean(others, axis=0) if power else joints[TIPS[1]]
    centre = 0.5 * (thumb + opposing)
    width = float(np.linalg.norm(thumb - opposing))
    y = (thumb - opposing) / width
    a = centre - joints[0]
    z = _unit(a - np.dot(a, y) * y)
    x = np.cross(y, z)
    return {"rotation": np.stack([x, y, z], axis=1), "position": centre - tcp_offset * z,
            "pregrasp": centre - (tcp_offset + pregrasp_distance) * z, "approach": z, "width": width,
            "power": power, "feasible": width <= max_width}


def draw_picture(out, frame_index: int = 40, k: int = 8, tcp_offset: float = 0.1034) -> None:
    """The README's picture: one HO-3D fixture frame (synthetic) sent as a detection to a fresh node
    with default parameters (and this gripper_tcp_offset); its hands and their gripper grasps drawn
    side by side."""
    from pathlib import Path

    from .env import DEFAULT_MODEL, OUT_DIR, NodeProcess, lease_domain, node_command, ros_context, wait_until
    from .geometry import quaternion_to_matrix
    from .ho3d import read_frames
    from .plot import draw_gripper_grasps
    frame = read_frames(Path(__file__).resolve().parents[2] / "fixtures" / "ho3d_mini").frames[frame_index]
    lease = lease_domain()
    node = NodeProcess(node_command(None, {"model_path": str(DEFAULT_MODEL), "num_samples": k,
                                           "gripper_tcp_offset": tcp_offset}),
                       lease.domain_id, OUT_DIR / "planner_picture_node.log")
    try:
        with ros_context(lease.domain_id) as context:
            client = PlannerClient(context)
            try:
                if not wait_until(client.connected, 60.0):
                    raise TimeoutError("the node's detections topic never appeared")
                stamp = 1_000_000_000
                client.detections_pub.publish(detection_array([detection_from_frame(frame, "d0", "opengl", frame.obj_name)],
                                                               stamp, "camera"))
                answer = client.wait_for("answers", stamp, 10.0)
            finally:
                client.close()
    finally:
        node.stop()
        lease.release()
    if answer is None or not answer.objects:
        raise RuntimeError(f"no answer from the node (log: {node.log_path})")
    grasps = answer.objects[0].grasps
    hands = np.array([[[p.x, p.y, p.z] for p in g.joints] for g in grasps])
    grippers = [{"position": np.array([g.gripper.pose.position.x, g.gripper.pose.position.y, g.gripper.pose.position.z]),
                 "rotation": quaternion_to_matrix(np.array([g.gripper.pose.orientation.x, g.gripper.pose.orientation.y,
                                                            g.gripper.pose.orientation.z, g.gripper.pose.orientation.w])),
                 "width": g.gripper.width, "feasible": g.gripper.feasible} for g in grasps]
    draw_gripper_grasps(frame.obj_corners, hands, grippers, tcp_offset,
                        f"{frame.obj_name} (synthetic frame {frame.key}): {len(grasps)} grasps, best score first", out)


if __name__ == "__main__":
    import argparse
    parser = argparse.ArgumentParser(description="Draw the README's picture of gripper grasps beside the hands")
    parser.add_argument("--out", default="docs/gripper_grasps.png")
    parser.add_argument("--frame", type=int, default=40, help="index of the fixture frame")
    parser.add_argument("-k", type=int, default=8, help="grasps to draw")
    args = parser.parse_args()
    draw_picture(args.out, args.frame, args.k)
