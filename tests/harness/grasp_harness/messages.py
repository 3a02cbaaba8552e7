"""HO-3D frames to the node's input messages, its answers back to numpy, and any message to YAML."""

from __future__ import annotations

import importlib
from dataclasses import dataclass

import numpy as np
import yaml
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PoseStamped
from grasp_pose_msgs.msg import HandGraspArray, ObjectBox

from .geometry import axis_angle_to_quaternion, points_from_convention, points_to_convention, \
    quaternion_to_convention
from .ho3d import Frame

# the node's topics, relative to its namespace
POSE_TOPIC = "object/pose"
BOX_TOPIC = "object/box"
HANDS_TOPIC = "grasp/hands"
MARKERS_TOPIC = "grasp/markers"
GRIPPER_POSES_TOPIC = "grasp/gripper_poses"
TOPIC_TYPES = {
    POSE_TOPIC: "geometry_msgs/msg/PoseStamped",
    BOX_TOPIC: "grasp_pose_msgs/msg/ObjectBox",
    HANDS_TOPIC: "grasp_pose_msgs/msg/HandGraspArray",
    MARKERS_TOPIC: "visualization_msgs/msg/MarkerArray",
}

NUM_JOINTS = 21


def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_stamp(ns: int) -> Time:
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def frame_to_messages(frame: Frame, stamp_ns: int, frame_id: str,
                      convention: str) -> tuple[PoseStamped, ObjectBox]:
    """The pose + box pair the node expects for one HO-3D frame, in `convention`, one stamp."""
    stamp = ns_to_stamp(stamp_ns)
    pose = PoseStamped()
    pose.header.stamp = stamp
    pose.header.frame_id = frame_id
    px, py, pz = points_to_convention(frame.obj_trans, convention)
    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = float(px), float(py), float(pz)
    qx, qy, qz, qw = quaternion_to_convention(axis_angle_to_quaternion(frame.obj_rot), convention)
    o = pose.pose.orientation
    o.x, o.y, o.z, o.w = float(qx), float(qy), float(qz), float(qw)

    box = ObjectBox()
    box.header.stamp = stamp
    box.header.frame_id = frame_id
    box.object_name = frame.obj_name
    box.corners = [Point(x=float(c[0]), y=float(c[1]), z=float(c[2]))
                   for c in points_to_convention(frame.obj_corners, convention)]
    return pose, box


@dataclass(frozen=True)
class Grasps:
    """The numeric content of one HandGraspArray, joints back in the OpenGL frame."""

    stamp_ns: int
    frame_id: str
    object_name: str
    model_id: str
    sample_indices: np.ndarray  # (K,)
    joints: np.ndarray  # (K, 21, 3), OpenGL frame
    mano_pose: np.ndarray  # (K, 48)
    mano_trans: np.ndarray  # (K, 3), OpenGL frame
    mano_betas: np.ndarray  # (K, 10)


def grasps_from_message(msg: HandGraspArray, convention: str) -> Grasps:
    """HandGraspArray -> arrays; positions converted from `convention` to the OpenGL frame.

    mano_pose is left as sent: its global rotation is in the input frame, and scoring only uses
    joints.
    """
    joints = np.array([[[p.x, p.y, p.z] for p in g.joints] for g in msg.grasps], dtype=np.float64)
    trans = np.array([[g.mano_trans.x, g.mano_trans.y, g.mano_trans.z] for g in msg.grasps],
                     dtype=np.float64)
    k = len(msg.grasps)
    return Grasps(
        stamp_ns=stamp_to_ns(msg.header.stamp),
        frame_id=msg.header.frame_id,
        object_name=msg.object_name,
        model_id=msg.model_id,
        sample_indices=np.array([g.sample_index for g in msg.grasps], dtype=np.int64),
        joints=points_from_convention(joints.reshape(k, NUM_JOINTS, 3), convention),
        mano_pose=np.array([np.asarray(g.mano_pose) for g in msg.grasps]).reshape(k, 48),
        mano_trans=points_from_convention(trans.reshape(k, 3), convention),
        mano_betas=np.array([np.asarray(g.mano_betas) for g in msg.grasps]).reshape(k, 10),
    )


def import_message_type(type_name: str):
    """'pkg/msg/Name' (or 'pkg/Name') -> the rclpy message class."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"message type {type_name!r} is not of the form pkg/msg/Name")
    package, kind, name = parts
    try:
        module = importlib.import_module(f"{package}.{kind}")
        return getattr(module, name)
    except (ImportError, AttributeError) as err:
        raise ValueError(f"message type {type_name} is not importable here ({err})") from err


def message_to_plain(msg):
    """A message as nested dicts/lists/scalars, fields in declaration order (like ros2 topic echo)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {name: message_to_plain(getattr(msg, name)) for name in msg.get_fields_and_field_types()}
    if isinstance(msg, np.ndarray):
        return [message_to_plain(v) for v in msg.tolist()]
    if isinstance(msg, (list, tuple)):
        return [message_to_plain(v) for v in msg]
    if isinstance(msg, (bytes, bytearray)):
        return list(msg)
    if isinstance(msg, np.generic):
        return msg.item()
    return msg


class _EchoDumper(yaml.SafeDumper):
    pass


def _represent_dict_in_order(dumper, data):
    return dumper.represent_mapping("tag:yaml.org,2002:map", data.items())


_EchoDumper.add_representer(dict, _represent_dict_in_order)


def message_to_yaml(msg) -> str:
    """YAML of one message in the layout of `ros2 topic echo` (block style, fields in order)."""
    return yaml.dump(message_to_plain(msg), Dumper=_EchoDumper, default_flow_style=False,
                     sort_keys=False, allow_unicode=True, width=1_000_000)
