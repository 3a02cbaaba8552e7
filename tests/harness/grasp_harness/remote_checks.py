"""A planner on another host, as the two-namespace test (tests/python/test_two_hosts.py) runs it in
the second namespace: it latches /tf_static base_link -> camera, waits for a node started with
`target_frame:=base_link`, then checks every way of asking, and reports JSON lines on stdout.

    python -m grasp_harness.remote_checks [--k K] [--timeout S]

Protocol on stdout / stdin, one line each:
  {"ready": true}                    the transform is latched: start the node now
  {"phase": "basic", ...}            after the first round; then it reads a line from stdin
  {"phase": "loss", ...}             after the second round (run once that line came: the test
                                     turns packet loss on in between); then it exits
Each round: detections on the topic, pose + box pairs, service calls of 1 x K and 10 x K. The
basic round first sends one detection 0.5 s after the node's readers match, which the latched
transform must already serve. A check that failed is named in the JSON's "failures".
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import rclpy
from grasp_pose_msgs.srv import GenerateGrasps
from tf2_msgs.msg import TFMessage

from .client import GraspClient
from .env import HO3D_MINI, ros_context, wait_until
from .ho3d import read_frames
from .messages import frame_to_messages
from .planner import PlannerClient, detection_array, detection_from_frame, transform

OFFSET = (0.25, -0.5, 1.0)  # base_link -> camera, a translation


def _emit(obj: dict) -> None:
    print(json.dumps(obj), flush=True)


def _detections(frames, stamp_ns: int):
    return detection_array([detection_from_frame(f, f"det{i}", "opengl", class_id=f.obj_name)
                            for i, f in enumerate(frames)], stamp_ns, "camera")


def _complete(answer_objects, k: int, objects: int) -> bool:
    return len(answer_objects) == objects and all(len(o.grasps) == k for o in answer_objects)


def run_round(planner: PlannerClient, pairs: GraspClient, frames, k: int, timeout_s: float, first_stamp: int,
              arrays: int, pair_count: int, calls: int) -> dict:
    failures: list[str] = []
    # detections on the topic, three objects each, all sent before any answer is awaited
    stamps = [first_stamp + i * 1_000_000 for i in range(arrays)]
    for i, stamp in enumerate(stamps):
        planner.detections_pub.publish(_detections(frames[3 * i % 200: 3 * i % 200 + 3], stamp))
        time.sleep(0.02)
    answered = 0
    for stamp in stamps:
        a = planner.wait_for("answers", stamp, timeout_s)
        if a is not None and a.header.frame_id == "base_link" and _complete(a.objects, k, 3):
            answered += 1
    if answered != arrays:
        failures.append(f"detections: {answered} of {arrays} answered whole in base_link")
    # pose + box pairs
    pair_stamps = set()
    for i in range(pair_count):
        stamp = first_stamp + 500_000_000 + i * 1_000_000
        pose, box = frame_to_messages(frames[i % len(frames)], stamp, "camera", "opengl")
        pairs.publish_pair(pose, box)
        pair_stamps.add(stamp)
        time.sleep(0.01)
    missing = pairs.wait_for_stamps(pair_stamps, timeout_s)
    wrong = [s for s in pair_stamps - missing
             if pairs.answers_for(s)[0].message.header.frame_id != "base_link"
             or len(pairs.answers_for(s)[0].message.grasps) != k]
    if missing or wrong:
        failures.append(f"pairs: {len(missing)} of {pair_count} unanswered, {len(wrong)} wrong")
    # the service, one call in flight
    service = {}
    for objects in (1, 10):
        latencies, failed = [], 0
        for i in range(calls):
            request = GenerateGrasps.Request(
                detections=_detections(frames[10 * i % 200: 10 * i % 200 + objects], first_stamp + 900_000_000 + i),
                num_samples=k)
            started = time.perf_counter()
            response = planner.call(request, timeout_s)
            if response is None or not response.success or not _complete(response.grasps.objects, k, objects):
                failed += 1
            else:
                latencies.append(1000.0 * (time.perf_counter() - started))
        service[f"{objects}x{k}"] = {
            "calls": calls, "failed": failed,
            "p50_ms": float(np.percentile(latencies, 50)) if latencies else None,
            "p99_ms": float(np.percentile(latencies, 99)) if latencies else None}
        if failed:
            failures.append(f"service {objects} x {k}: {failed} of {calls} calls without a whole answer")
    return {"detections": arrays, "detections_answered": answered, "pairs": pair_count,
            "pairs_missing": len(missing), "service": service, "failures": failures}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--k", type=int, default=16, help="the node's num_samples")
    parser.add_argument("--timeout", type=float, default=20.0, help="seconds for the node, and for each answer")
    parser.add_argument("--loss-arrays", type=int, default=60)
    parser.add_argument("--loss-pairs", type=int, default=200)
    parser.add_argument("--loss-calls", type=int, default=10)
    args = parser.parse_args(argv)
    frames = read_frames(HO3D_MINI).frames
    with ros_context(None) as context:
        planner = PlannerClient(context, node_name="remote_planner")
        pairs = GraspClient(context, node_name="remote_pairs")
        try:
            planner.tf_static_pub.publish(TFMessage(transforms=[
                transform("base_link", "camera", 0, np.array(OFFSET), np.array([0.0, 0.0, 0.0, 1.0]))]))
            _emit({"ready": True})
            if not wait_until(lambda: planner.connected() and planner.tf_static_pub.get_subscription_count() > 0
                              and pairs.node_is_connected() and planner.service.service_is_ready(),
                              3 * args.timeout):
                _emit({"phase": "basic", "failures": ["the node was never discovered across the link"]})
                return 1
            matched = time.monotonic()
            time.sleep(0.5)
            failures = []
            stamp = 1_000_000_000
            planner.detections_pub.publish(_detections(frames[:1], stamp))
            first = planner.wait_for("answers", stamp, args.timeout)
            if first is None or first.header.frame_id != "base_link":
                failures.append(f"the detection sent {time.monotonic() - matched:.2f} s after the match "
                                "was not answered in base_link (latched transform late)")
            time.sleep(1.5)  # the node's response writer matches the client's reader after the request side
            basic = run_round(planner, pairs, frames, args.k, args.timeout, 10_000_000_000, 5, 20, 3)
            basic["failures"] = failures + basic["failures"]
            _emit({"phase": "basic", **basic})
            sys.stdin.readline()
            loss = run_round(planner, pairs, frames, args.k, args.timeout, 100_000_000_000,
                             args.loss_arrays, args.loss_pairs, args.loss_calls)
            _emit({"phase": "loss", **loss})
            return 0 if not basic["failures"] and not loss["failures"] else 1
        finally:
            pairs.close()
            planner.close()
            rclpy.logging.get_logger("remote_checks").info("done")


if __name__ == "__main__":
    sys.exit(main())
