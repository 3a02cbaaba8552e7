"""The node's answers read straight from their serialised bytes into numpy arrays.

rclpy turns a `HandGraspArray` into Python objects field by field: some 30 nested messages a grasp
(21 joints, poses, vectors), 1.5 to 3 ms for an answer of 16 grasps, more than the node takes to make
it. A `HandGrasp` holds no strings and no sequences, so in the serialised message (CDR, as every
ROS 2 middleware writes it by default) the grasps of an answer are records of one fixed layout one
after the other, 8-byte aligned: numpy reads them as one structured array without a copy. A
subscription made with `raw=True` hands its callback those bytes:

    node.create_subscription(HandGraspArray, "/grasp/hands", lambda data: plan(read_hand_grasp_array(data)), 10, raw=True)

`read_hand_grasp_array(data).grasps["joints"]` is then a (K, 21, 3) array, `["gripper"]["pose"]
["position"]` (K, 3), `["score"]` (K,), and so on: the fields of `msg/HandGrasp.msg` by their names,
a `Point` or `Vector3` as 3 numbers and a `Quaternion` as 4 (x, y, z, w). `read_detection_grasps`
reads a `DetectionGrasps` likewise. Bytes that do not hold such a message give a ValueError saying
where they stop making sense.
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass

import numpy as np

# The encapsulation of little-endian plain CDR, what the ROS 2 middlewares write on little-endian
# hosts such as x86_64 and aarch64 (two option bytes follow); any other encoding is refused.
_CDR_LE = b"\x00\x01"
_ENCAPSULATION_BYTES = 4

# msg/HandGrasp.msg and the messages it holds, member by member: (name, primitive or struct, shape).
_POSE = [("position", "f8", (3,)), ("orientation", "f8", (4,))]
_QUALITY = [("penetration_depth", "f4", ()), ("fingertip_contact", "?", (5,)), ("thumb_opposed", "?", ()),
            ("anatomical", "u1", ())]
_GRIPPER = [("pose", _POSE, ()), ("pregrasp_pose", _POSE, ()), ("approach", "f8", (3,)), ("width", "f8", ()),
            ("mode", "u1", ()), ("feasible", "?", ())]
HAND_GRASP = [("joints", "f8", (21, 3)), ("mano_pose", "f4", (48,)), ("mano_trans", "f8", (3,)),
              ("mano_betas", "f4", (10,)), ("sample_index", "u4", ()), ("score", "f4", ()),
              ("quality", _QUALITY, ()), ("gripper", _GRIPPER, ())]


def _align(offset: int, alignment: int) -> int:
    return -(-offset // alignment) * alignment


def _first_alignment(member) -> int:
    _, kind, _ = member
    return _first_alignment(kind[0]) if isinstance(kind, list) else np.dtype(kind).itemsize


def _layout(members: list, offset: int) -> tuple[np.dtype, int]:
    """The dtype of a struct whose first member lies at `offset` (from the start of the CDR body,
    which sets every alignment: each primitive on a multiple of its size), and where it ends.
    Offsets in the dtype are relative to the struct's first member."""
    names, formats, offsets = [], [], []
    start = None
    for member in members:
        name, kind, shape = member
        offset = _align(offset, _first_alignment(member))
        if start is None:
            start = offset
        if isinstance(kind, list):
            dtype, end = _layout(kind, offset)
        else:
            dtype = np.dtype((f"<{kind}", shape)) if shape else np.dtype(f"<{kind}")
            end = offset + dtype.itemsize
        names.append(name)
        formats.append(dtype)
        offsets.append(offset - start)
        offset = end
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": offset - start}), offset


@functools.cache
def hand_grasp_dtype() -> tuple[np.dtype, int]:
    """(dtype of one HandGrasp record in a sequence, the bytes of it that hold members). A record
    starts 8-byte aligned (its first member is a float64), so every one has the same layout, and
    the dtype's itemsize is the stride from one to the next."""
    dtype, end = _layout(HAND_GRASP, 0)
    fields = [dtype.fields[name] for name in dtype.names]
    strided = np.dtype({"names": list(dtype.names), "formats": [f[0] for f in fields],
                        "offsets": [f[1] for f in fields], "itemsize": _align(end, 8)})
    return strided, end


@dataclass
class HandGrasps:
    """A `HandGraspArray`; `grasps` is a structured array, one record per grasp (a view of the
    message's bytes, read-only)."""

    stamp_ns: int
    frame_id: str
    detection_id: str
    object_name: str
    model_id: str
    grasps: np.ndarray
    requested: int
    message: str


@dataclass
class DetectionGraspsView:
    """A `DetectionGrasps`: one `HandGrasps` per object answered."""

    stamp_ns: int
    frame_id: str
    model_id: str
    objects: list[HandGrasps]
    skipped: int


class _Reader:
    """CDR primitives in order, each aligned as CDR aligns it; errors say where the bytes end."""

    def __init__(self, data: bytes, what: str):
        self.data = memoryview(data)
        self.what = what
        if len(data) < _ENCAPSULATION_BYTES or bytes(self.data[:2]) != _CDR_LE:
            raise ValueError(f"{what}: {len(data)} bytes that do not start as little-endian plain CDR "
                             f"(00 01): {bytes(self.data[:4]).hex(' ')}")
        self.body = self.data[_ENCAPSULATION_BYTES:]
        self.offset = 0

    def _take(self, alignment: int, size: int, field: str) -> memoryview:
        start = _align(self.offset, alignment)
        if start + size > len(self.body):
            raise ValueError(f"{self.what}: {field} needs bytes {start}..{start + size} of the body, "
                             f"which has {len(self.body)}")
        self.offset = start + size
        return self.body[start:start + size]

    def u32(self, field: str) -> int:
        return struct.unpack("<I", self._take(4, 4, field))[0]

    def i32(self, field: str) -> int:
        return struct.unpack("<i", self._take(4, 4, field))[0]

    def string(self, field: str) -> str:
        size = self.u32(f"{field}'s length")
        raw = bytes(self._take(1, size, field))
        if size == 0 or raw[-1] != 0:
            raise ValueError(f"{self.what}: {field} is not a NUL-terminated string ({size} bytes)")
        try:
            return raw[:-1].decode("utf-8")
        except UnicodeDecodeError as err:
            raise ValueError(f"{self.what}: {field} is not UTF-8 ({err})") from None

    def stamp_ns(self, field: str) -> int:
        return self.i32(f"{field}.sec") * 1_000_000_000 + self.u32(f"{field}.nanosec")

    def records(self, field: str) -> np.ndarray:
        count = self.u32(f"{field}'s length")
        dtype, used = hand_grasp_dtype()
        start = _align(self.offset, 8)
        if count == 0:
            return np.zeros(0, dtype)
        self._take(8, (count - 1) * dtype.itemsize + used, f"{field} ({count} grasps)")
        # the last record's padding up to the stride is covered by the members that follow it in
        # any message that holds a HandGraspArray (requested, message: at least 9 bytes)
        if start + count * dtype.itemsize > len(self.body):
            raise ValueError(f"{self.what}: the body ends right after {field} ({count} grasps)")
        return np.frombuffer(self.body, dtype, count=count, offset=start)


def _hand_grasps(r: _Reader, field: str) -> HandGrasps:
    stamp = r.stamp_ns(f"{field}header.stamp")
    frame_id = r.string(f"{field}header.frame_id")
    detection_id, object_name, model_id = (r.string(f"{field}{name}") for name in ("detection_id", "object_name", "model_id"))
    grasps = r.records(f"{field}grasps")
    return HandGrasps(stamp, frame_id, detection_id, object_name, model_id, grasps,
                      requested=r.u32(f"{field}requested"), message=r.string(f"{field}message"))


def read_hand_grasp_array(data: bytes) -> HandGrasps:
    """A serialised `grasp_pose_msgs/msg/HandGraspArray` (what a raw subscription receives)."""
    return _hand_grasps(_Reader(data, "HandGraspArray"), "")


def read_detection_grasps(data: bytes) -> DetectionGraspsView:
    """A serialised `grasp_pose_msgs/msg/DetectionGrasps`."""
    r = _Reader(data, "DetectionGrasps")
    stamp, frame_id, model_id = r.stamp_ns("header.stamp"), r.string("header.frame_id"), r.string("model_id")
    objects = [_hand_grasps(r, f"objects[{i}].") for i in range(r.u32("objects' length"))]
    return DetectionGraspsView(stamp, frame_id, model_id, objects, skipped=r.u32("skipped"))
