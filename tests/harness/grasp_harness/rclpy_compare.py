"""What a Python planner feels: our node against an rclpy + PyTorch node, timed from rclpy.

compare_latency: our node (the release binary) and the anchor (anchor_node: the dissertation's
decoder in PyTorch inside an rclpy node) are started side by side, each on a ROS domain of its own,
and probed from this process with one pair in flight at a time (replay.probe, the probe of
--latency-sweep), in interleaved rounds so that both meet the same machine load. Figures: p50/p99
per round and pooled over the rounds, and the ratio of the pooled p99s (anchor over ours). Each
client takes its answers one way, from a node of its own (probe_answers for the last two):
- as rclpy's message objects, from ours and from the anchor: the comparison as first asked;
- as bytes read into numpy (raw_answers, a raw subscription), from ours and from the anchor: what a
  planner that skips rclpy's per-message objects waits, and the same comparison for it;
- only grasp/gripper_poses, from ours: what a planner that needs the gripper poses alone waits (the
  anchor publishes none, so there is nothing to compare).

service_round_trip: calls of our node's generate_grasps service from an rclpy client, `objects`
detections of K grasps each and one call in flight, timed from call_async to the response; a call
counts as answered only with success and K grasps for every detection.

deserialise_cost: what rclpy spends turning one answer (a HandGraspArray of K grasps, 21 Points
each, and the PoseArray of its gripper poses) into Python objects, rclpy.serialization.
deserialize_message timed in a loop (the conversion a subscription runs before its callback), and
what raw_answers takes to read the same HandGraspArray's bytes.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import sys
import time
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import Point, Pose, PoseArray
from grasp_pose_msgs.msg import HandGrasp, HandGraspArray
from rclpy.serialization import deserialize_message, serialize_message

from .client import GraspClient
from .env import OUT_DIR, NodeProcess, lease_domain, node_command, ros_context
from .ho3d import Frame
from .messages import frame_to_messages, stamp_to_ns
from .planner import PlannerClient, detection_array, detection_from_frame
from .raw_answers import HandGrasps, read_hand_grasp_array
from .replay import (FRAME_IDS, WARM_UP_PAIRS, ClockStamps, NodeSettings, ReplaySettings,
                     connected_client, probe, probe_settings, summarise_latency)
from .service_call import MATCH_SETTLE_S

OURS = "grasp_pose_gen"
ANCHOR = "rclpy + PyTorch"
OURS_RAW = "grasp_pose_gen, raw"  # the hands read from the bytes (raw_answers)
ANCHOR_RAW = "rclpy + PyTorch, raw"
OURS_POSES = "grasp_pose_gen, poses"  # our node, its client taking grasp/gripper_poses alone


@dataclass
class CompareSettings:
    k: int = 16
    pairs: int = 200  # per node and round
    rounds: int = 3
    anchor_threads: int = 0  # 0: torch's default
    timeout_s: float = 10.0
    our_command: list[str] | None = None  # None: the release binary with the params file


def _targets(settings: CompareSettings) -> dict[str, NodeSettings]:
    anchor = [sys.executable, "-m", "grasp_harness.anchor_node"]

    def ours(client: str, answers: str, log: str) -> NodeSettings:
        return NodeSettings(command_base=settings.our_command, client_name=client, client_answers=answers,
                            log_path=OUT_DIR / log)

    def theirs(client: str, answers: str, log: str) -> NodeSettings:
        return NodeSettings(command_base=anchor, params={"threads": settings.anchor_threads},
                            client_name=client, client_answers=answers, log_path=OUT_DIR / log)
    return {OURS: ours("probe_ours", "hands", "compare_ours.log"),
            ANCHOR: theirs("probe_anchor", "hands", "compare_anchor.log"),
            OURS_RAW: ours("probe_ours_raw", "hands_raw", "compare_ours_raw.log"),
            ANCHOR_RAW: theirs("probe_anchor_raw", "hands_raw", "compare_anchor_raw.log"),
            OURS_POSES: ours("probe_ours_poses", "gripper_poses", "compare_ours_poses.log")}


def _answer_facts(message: PoseArray | HandGrasps) -> tuple[int, int, str]:
    """(grasps, stamp in ns, frame) of an answer taken as gripper poses or read raw."""
    if isinstance(message, PoseArray):
        return len(message.poses), stamp_to_ns(message.header.stamp), message.header.frame_id
    return len(message.grasps), message.stamp_ns, message.frame_id


def probe_answers(client: GraspClient, frames: list[Frame], n: int, k: int, timeout_s: float) -> dict:
    """`n` pairs of `frames` (cycled), each sent once the answer before it came, timed to the
    answer the client takes (its gripper poses, or the hands read raw); summarised as
    summarise_latency does. An answer of other than `k` grasps, or of another stamp or frame, is
    malformed, as is one the raw reader refused (it never arrives as an answer)."""
    stamps, frame_id = ClockStamps(), FRAME_IDS["opengl"]
    latencies, missing, malformed = [], 0, 0
    for i in range(n):
        stamp, refused = stamps.next(), client.unreadable
        sent = client.publish_pair(*frame_to_messages(frames[i % len(frames)], stamp, frame_id, "opengl"))
        answer = client.wait_for_answer(stamp, timeout_s)
        if answer is None:
            malformed += client.unreadable > refused
            missing += client.unreadable == refused
            continue
        if _answer_facts(answer.message) != (k, stamp, frame_id):
            malformed += 1
            continue
        latencies.append((answer.received_ns - sent) / 1e6)
    return {**_percentiles_ms(latencies), "sent": n, "missing": missing, "malformed": malformed,
            "latencies_ms": latencies}


def _percentiles_ms(latencies: list[float]) -> dict:
    if not latencies:
        return {"latency_ms_p50": None, "latency_ms_p99": None, "answered": 0}
    return {"latency_ms_p50": float(np.percentile(latencies, 50)),
            "latency_ms_p99": float(np.percentile(latencies, 99)), "answered": len(latencies)}


def compare_latency(frames: list[Frame], settings: CompareSettings) -> dict:
    targets = _targets(settings)
    one_in_flight = probe_settings(settings.k, ReplaySettings(timeout_s=settings.timeout_s))
    latencies: dict[str, list[float]] = {name: [] for name in targets}
    rounds = []
    with contextlib.ExitStack() as stack:
        connected = {name: stack.enter_context(connected_client(node, settings.k, "opengl"))
                     for name, node in targets.items()}

        def probe_one(name: str, pairs: int) -> dict:
            client, node = connected[name]
            if targets[name].client_answers != "hands":
                return probe_answers(client, frames, pairs, settings.k, settings.timeout_s)
            results = probe(client, frames, pairs, one_in_flight, node)
            return {**summarise_latency(results), "latencies_ms": [r.latency_ms for r in results if r.answered]}

        for name in connected:
            probe_one(name, WARM_UP_PAIRS)
        for _ in range(settings.rounds):
            row = {}
            for name in connected:
                row[name] = probe_one(name, settings.pairs)
                latencies[name] += row[name].pop("latencies_ms")
            rounds.append(row)
    pooled = {name: _percentiles_ms(values) for name, values in latencies.items()}

    def p99_ratio(anchor: str, ours: str) -> float | None:
        theirs, mine = pooled[anchor]["latency_ms_p99"], pooled[ours]["latency_ms_p99"]
        return theirs / mine if theirs and mine else None
    return {"k": settings.k, "pairs_per_round": settings.pairs, "rounds": rounds, "pooled": pooled,
            "objects_over_raw_ms_p50": objects_over_raw(pooled),
            "p99_ratio_anchor_over_ours": p99_ratio(ANCHOR, OURS),
            "p99_ratio_anchor_over_ours_raw": p99_ratio(ANCHOR_RAW, OURS_RAW),
            "anchor_threads": settings.anchor_threads or "torch default",
            "torch": _version("torch"), "rclpy": _version("ros-rclpy")}


def objects_over_raw(pooled: dict) -> dict[str, float]:
    """Per node, how much later (p50, ms) a client had the answer as rclpy's message objects than
    read raw: what rclpy's conversion costs one answer at a time, as a planner takes them (colder
    than deserialize_message in a loop)."""
    gaps = {}
    for objects, raw in ((OURS, OURS_RAW), (ANCHOR, ANCHOR_RAW)):
        taken, read = (pooled.get(name, {}).get("latency_ms_p50") for name in (objects, raw))
        if taken is not None and read is not None:
            gaps[objects] = taken - read
    return gaps


SERVICE_WARM_UP_CALLS = 10


def service_round_trip(frames: list[Frame], calls: int, k: int, timeout_s: float,
                       our_command: list[str] | None = None, objects: int = 1) -> dict:
    """p50/p99 of `calls` generate_grasps calls of `objects` detections and `k` grasps each, after
    a warm-up, from a client of a node started here."""
    with lease_domain() as lease:
        node = NodeProcess(node_command(our_command, {"num_samples": k}), lease.domain_id,
                           OUT_DIR / "compare_service.log")
        try:
            with ros_context(lease.domain_id) as context:
                planner = PlannerClient(context, node_name="service_probe")
                try:
                    if not planner.service.wait_for_service(timeout_sec=timeout_s):
                        raise RuntimeError(f"the node's generate_grasps service never appeared:\n{node.log_text()}")
                    time.sleep(MATCH_SETTLE_S)
                    _timed_calls(planner, frames, SERVICE_WARM_UP_CALLS, timeout_s, 0, objects, k)
                    latencies, failed = _timed_calls(planner, frames, calls, timeout_s,
                                                     SERVICE_WARM_UP_CALLS, objects, k)
                finally:
                    planner.close()
        finally:
            node.stop()
    return {"k": k, "objects": objects, "calls": calls, "failed": failed, **_percentiles_ms(latencies)}


def _timed_calls(planner: PlannerClient, frames: list[Frame], calls: int, timeout_s: float,
                 first_stamp: int, objects: int, k: int) -> tuple[list[float], int]:
    """Milliseconds of each complete answer, and the count of the others; call i asks for stamp
    first_stamp + i + 1 s, so none is the repeat of an earlier request."""
    from grasp_pose_msgs.srv import GenerateGrasps
    latencies, failed = [], 0
    for i in range(calls):
        detections = [detection_from_frame(frames[(i * objects + j) % len(frames)], f"det{j}", "opengl")
                      for j in range(objects)]
        request = GenerateGrasps.Request(detections=detection_array(detections, (first_stamp + i + 1) * 10**9, "camera"),
                                         num_samples=k)
        started = time.perf_counter_ns()
        response = planner.call(request, timeout_s)
        if response is None or not response.success \
                or [len(o.grasps) for o in response.grasps.objects] != [k] * objects:
            failed += 1
        else:
            latencies.append((time.perf_counter_ns() - started) / 1e6)
    return latencies, failed


def _version(distribution: str) -> str | None:
    try:
        return importlib.metadata.version(distribution)
    except importlib.metadata.PackageNotFoundError:  # beside a ROS install rclpy is no wheel
        return None


def sample_answer(k: int) -> HandGraspArray:
    """An answer of `k` grasps shaped like the node's, with arbitrary finite values."""
    rng = np.random.default_rng(0)
    msg = HandGraspArray(object_name="003_cracker_box", model_id="sample")
    msg.header.frame_id = "ho3d_camera"
    for s in range(k):
        grasp = HandGrasp(sample_index=s, mano_pose=rng.normal(size=48).astype(np.float32),
                          mano_betas=np.zeros(10, dtype=np.float32))
        grasp.joints = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in rng.normal(size=(21, 3))]
        msg.grasps.append(grasp)
    return msg


def sample_gripper_poses(k: int) -> PoseArray:
    """grasp/gripper_poses of an answer of `k` grasps, with arbitrary finite values."""
    rng = np.random.default_rng(0)
    msg = PoseArray()
    msg.header.frame_id = "ho3d_camera"
    for position in rng.normal(size=(k, 3)):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in position)
        msg.poses.append(pose)
    return msg


def deserialise_cost(ks: tuple[int, ...], repeats: int) -> dict:
    """p50/p99 of taking one answer of K grasps, per K, in microseconds: rclpy deserialising the
    HandGraspArray (grasp/hands) and its gripper poses alone (grasp/gripper_poses), and raw_answers
    reading the HandGraspArray's bytes."""
    figures = {}
    for k in ks:
        answer, poses = serialize_message(sample_answer(k)), serialize_message(sample_gripper_poses(k))
        ways = ((f"k{k}", "HandGraspArray", answer, lambda d: deserialize_message(d, HandGraspArray)),
                (f"poses_k{k}", "PoseArray", poses, lambda d: deserialize_message(d, PoseArray)),
                (f"raw_k{k}", "raw_answers", answer, read_hand_grasp_array))
        for key, name, data, take in ways:
            for _ in range(min(repeats, 100)):  # warm-up
                take(data)
            times_us = []
            for _ in range(repeats):
                started = time.perf_counter_ns()
                take(data)
                times_us.append((time.perf_counter_ns() - started) / 1e3)
            figures[key] = {"k": k, "message": name, "bytes": len(data), "repeats": repeats,
                            "p50_us": float(np.percentile(times_us, 50)),
                            "p99_us": float(np.percentile(times_us, 99))}
    return figures


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def format_comparison(figures: dict) -> str:
    lat = figures["latency"]
    lines = [f"answer latency from rclpy, K = {lat['k']}, one pair in flight, "
             f"{lat['pairs_per_round']} pairs per node and round (anchor: torch {lat['torch']}, "
             f"threads {lat['anchor_threads']})",
             f"{'node':<24} {'round':>5} {'p50 ms':>8} {'p99 ms':>8} {'answered':>9}"]
    for i, row in enumerate(lat["rounds"], 1):
        for name, f in row.items():
            lines.append(f"{name:<24} {i:>5} {_ms(f['latency_ms_p50']):>8} "
                         f"{_ms(f['latency_ms_p99']):>8} {f['answered']:>4}/{f['sent']:<4}")
    for name, f in lat["pooled"].items():
        lines.append(f"{name:<24} {'all':>5} {_ms(f['latency_ms_p50']):>8} "
                     f"{_ms(f['latency_ms_p99']):>8} {f['answered']:>9}")
    for anchor, ours, key in ((ANCHOR, OURS, "p99_ratio_anchor_over_ours"),
                              (ANCHOR_RAW, OURS_RAW, "p99_ratio_anchor_over_ours_raw")):
        lines.append(f"p99 {anchor} / {ours}: " + ("-" if lat[key] is None else f"{lat[key]:.2f}x"))
    lines.append(f"(raw: the hands' bytes read into numpy by grasp_harness.raw_answers; {OURS_POSES}: "
                 "a client of our grasp/gripper_poses alone, no ratio: the anchor publishes no gripper poses)")
    for name, gap in lat["objects_over_raw_ms_p50"].items():
        lines.append(f"the answers as rclpy objects, not read raw, came {gap:.2f} ms later (p50) from {name}")
    if figures.get("service"):
        lines.append(format_service(figures["service"]))
    lines.append("taking one answer, in a loop: rclpy.serialization.deserialize_message, or raw_answers reading its bytes:")
    for f in figures["deserialise"].values():
        lines.append(f"  {f['message']:<14} K = {f['k']:>3}: {f['bytes']:>6} bytes, p50 {f['p50_us']:.0f} us, "
                     f"p99 {f['p99_us']:.0f} us ({f['repeats']} runs)")
    return "\n".join(lines)


def format_service(service: dict) -> str:
    return (f"service round trip from rclpy, {service['objects']} detection(s) x K = {service['k']}, one call "
            f"in flight: p50 {_ms(service['latency_ms_p50'])} ms, p99 {_ms(service['latency_ms_p99'])} ms "
            f"({service['answered']} of {service['calls']} answered)")
