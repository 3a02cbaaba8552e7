"""The golden bag: input pairs from the committed fixture and what the shipped default model answered
to them, so that a replay through a fresh node can be checked to reproduce them exactly.

    grasp-golden record OUT_BAG [--per-sequence 3] [--k 4] [--seed 7]
    grasp-golden check BAG

The node's parameters go into the bag's metadata (custom_data), so `check` starts the node the way
`record` did. Outputs are compared as messages (every field, floats bit for bit), not as bytes:
CDR padding is not specified to be zero.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from rclpy.serialization import deserialize_message, serialize_message

from .bag import BagWriter, qos_to_rosbags, read_messages
from .client import NEW_READER_SETTLE_S, GraspClient
from .env import DEFAULT_MODEL, OUT_DIR, wait_until
from .ho3d import Frame
from .messages import BOX_TOPIC, HANDS_TOPIC, MARKERS_TOPIC, POSE_TOPIC, TOPIC_TYPES, \
    frame_to_messages, import_message_type, stamp_to_ns
from .replay import NodeSettings, connected_client, in_stamp_order, video_stamps

CUSTOM_PREFIX = "grasp_pose_gen."
ANSWER_TIMEOUT_S = 10.0


def pick_frames(frames: list[Frame], per_sequence: int) -> list[Frame]:
    """`per_sequence` frames of each sequence, spread over it, in stamp order."""
    by_sequence: dict[str, list[Frame]] = {}
    for f in frames:
        by_sequence.setdefault(f.sequence, []).append(f)
    picked = []
    for seq_frames in by_sequence.values():
        step = max(1, len(seq_frames) // per_sequence)
        picked += seq_frames[::step][:per_sequence]
    return in_stamp_order(picked)


@dataclass
class _Collected:
    """Raw outputs (CDR bytes) with their receive time, by stamp."""

    hands: dict[int, tuple[int, bytes]] = field(default_factory=dict)
    markers: dict[int, tuple[int, bytes]] = field(default_factory=dict)


def _collect_raw_outputs(client: GraspClient) -> _Collected:
    """Raw subscriptions beside the client's own, so the bag stores the node's own bytes; returns
    once they are matched with the node's publishers."""
    collected = _Collected()
    subscriptions = []
    for topic, store in ((HANDS_TOPIC, collected.hands), (MARKERS_TOPIC, collected.markers)):
        msg_type = import_message_type(TOPIC_TYPES[topic])

        def on_raw(data: bytes, store=store, msg_type=msg_type) -> None:
            message = deserialize_message(data, msg_type)
            header = message.header if hasattr(message, "header") else message.markers[0].header
            store[stamp_to_ns(header.stamp)] = (time.time_ns(), data)

        subscriptions.append(client.node.create_subscription(msg_type, topic, on_raw, client.qos,
                                                             raw=True))
    if not wait_until(lambda: all(s.get_publisher_count() > 0 for s in subscriptions), 10.0):
        raise TimeoutError("the node's grasp/hands and grasp/markers publishers did not match")
    time.sleep(NEW_READER_SETTLE_S)
    return collected


def record_golden(out: Path, frames: list[Frame], k: int, seed: int, model: Path = DEFAULT_MODEL,
                  storage: str = "mcap", command_base: list[str] | None = None,
                  log_path: Path = OUT_DIR / "golden_node.log") -> dict:
    """Feeds `frames` to a fresh node one pair at a time and writes inputs and outputs to `out`."""
    params = {"num_samples": k, "seed": seed, "model_path": str(model), "input_convention": "opengl"}
    settings = NodeSettings(command_base=command_base, params=params, log_path=log_path)
    inputs = []
    with connected_client(settings, k, "opengl") as (client, node):
        collected = _collect_raw_outputs(client)
        for frame, stamp in zip(frames, video_stamps(frames)):
            pose, box = frame_to_messages(frame, stamp, "ho3d_camera", "opengl")
            sent = time.time_ns()
            client.publish_pair(pose, box)
            inputs.append((sent, stamp, pose, box))
            if client.wait_for_answer(stamp, ANSWER_TIMEOUT_S) is None:
                raise RuntimeError(f"no answer for {frame.key}; node log:\n{node.log_text()}")
            deadline = time.monotonic() + ANSWER_TIMEOUT_S
            while (stamp not in collected.hands or stamp not in collected.markers) and \
                    time.monotonic() < deadline:
                time.sleep(0.005)
            if stamp not in collected.hands or stamp not in collected.markers:
                raise RuntimeError(f"outputs of {frame.key} did not all arrive")
        offered = {topic: [qos_to_rosbags(i.qos_profile)
                           for i in client.node.get_publishers_info_by_topic(f"/{topic}")]
                   for topic in TOPIC_TYPES}
        model_id = deserialize_message(next(iter(collected.hands.values()))[1],
                                       import_message_type(TOPIC_TYPES[HANDS_TOPIC])).model_id
    writer = BagWriter(out, storage)
    for topic in (POSE_TOPIC, BOX_TOPIC, HANDS_TOPIC, MARKERS_TOPIC):
        writer.add_topic(f"/{topic}", TOPIC_TYPES[topic], offered[topic])
    for key, value in {**{n: str(v) for n, v in params.items() if n != "model_path"},
                       "model_id": model_id}.items():
        writer.writer.set_custom_data(CUSTOM_PREFIX + key, value)
    for sent, stamp, pose, box in inputs:
        writer.write(f"/{POSE_TOPIC}", sent, serialize_message(pose))
        writer.write(f"/{BOX_TOPIC}", sent + 1, serialize_message(box))
        writer.write(f"/{HANDS_TOPIC}", *collected.hands[stamp])
        writer.write(f"/{MARKERS_TOPIC}", *collected.markers[stamp])
    writer.close()
    return {"pairs": len(inputs), "model_id": model_id, "k": k, "seed": seed}


def golden_params(bag: Path) -> dict[str, str]:
    """The node parameters and model_id that `record_golden` stored in the bag's custom_data."""
    import yaml
    meta = yaml.safe_load((Path(bag) / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    custom = meta.get("custom_data") or {}
    return {k[len(CUSTOM_PREFIX):]: v for k, v in custom.items() if k.startswith(CUSTOM_PREFIX)}


@dataclass
class GoldenCheck:
    pairs: int
    reproduced: int
    mismatches: list[str]


def check_golden(bag: Path, model: Path = DEFAULT_MODEL, command_base: list[str] | None = None,
                 log_path: Path = OUT_DIR / "golden_check_node.log", passes: int = 1) -> GoldenCheck:
    """Plays the bag's inputs one pair at a time through a fresh node started with the recorded
    parameters, `passes` times back to back (the second pass goes back in time, as a looped bag
    does), and compares every answer (hands and markers) with the recorded one."""
    params = golden_params(bag)
    k = int(params["num_samples"])
    node_params = {"num_samples": k, "seed": int(params["seed"]), "model_path": str(model),
                   "input_convention": params["input_convention"]}
    messages = read_messages(bag)
    inputs = _pairs_by_stamp(messages, (POSE_TOPIC, BOX_TOPIC))
    expected = _pairs_by_stamp(messages, (HANDS_TOPIC, MARKERS_TOPIC))
    settings = NodeSettings(command_base=command_base, params=node_params, log_path=log_path)
    mismatches = []
    reproduced = 0
    marker_type = import_message_type(TOPIC_TYPES[MARKERS_TOPIC])
    with connected_client(settings, k, params["input_convention"]) as (client, node):
        collected = _collect_raw_outputs(client)
        for nth in range(passes):
            for stamp in sorted(inputs):
                collected.markers.pop(stamp, None)
                client.publish_pair(*inputs[stamp])
                answer = client.wait_for_answer(stamp, ANSWER_TIMEOUT_S, nth)
                if answer is None:
                    mismatches.append(f"pass {nth + 1}, stamp {stamp}: no answer")
                    continue
                deadline = time.monotonic() + ANSWER_TIMEOUT_S
                while stamp not in collected.markers and time.monotonic() < deadline:
                    time.sleep(0.005)
                got_markers = (deserialize_message(collected.markers[stamp][1], marker_type)
                               if stamp in collected.markers else None)
                want_hands, want_markers = expected.get(stamp, (None, None))
                problems = [what for what, got, want in (("grasp/hands", answer.message, want_hands),
                                                         ("grasp/markers", got_markers, want_markers))
                            if got != want]
                if problems:
                    mismatches.append(f"pass {nth + 1}, stamp {stamp}: {' and '.join(problems)} differ")
                else:
                    reproduced += 1
    return GoldenCheck(pairs=len(inputs) * passes, reproduced=reproduced, mismatches=mismatches)


def _pairs_by_stamp(messages, topics: tuple[str, str]) -> dict[int, tuple]:
    """stamp -> (message of topics[0], message of topics[1]), deserialised."""
    found: dict[int, dict[str, object]] = {}
    for m in messages:
        topic = m.topic.lstrip("/")
        if topic not in topics:
            continue
        msg = deserialize_message(m.data, import_message_type(m.type_name))
        header = msg.header if hasattr(msg, "header") else msg.markers[0].header
        found.setdefault(stamp_to_ns(header.stamp), {})[topic] = msg
    return {s: (d.get(topics[0]), d.get(topics[1])) for s, d in found.items()}
