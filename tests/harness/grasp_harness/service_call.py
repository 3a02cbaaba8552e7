"""One call of the node's generate_grasps service from a process of its own: for DDS settings that
a process reads from its environment when it creates its first participant (a Fast DDS profile,
ROS_AUTOMATIC_DISCOVERY_RANGE), which a test process that already made participants cannot change.
The request and the response travel as CDR files.

    python -m grasp_harness.service_call REQUEST.cdr RESPONSE.cdr [--service NAME] [--timeout S]

On ROS_DOMAIN_ID. Exit status 0 with the response written; 3 when the service never appeared;
4 when no response came in time.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

import rclpy
from grasp_pose_msgs.srv import GenerateGrasps
from rclpy.serialization import deserialize_message, serialize_message

from .env import ros_context
from .planner import SERVICE
from .spinning import BackgroundSpin

NO_SERVICE = 3
NO_RESPONSE = 4
# RustDDS matches the node's response writer with a new client's reader a little after the
# request side: a request sent before that is answered into the void
MATCH_SETTLE_S = 2.0


def call_once(request: GenerateGrasps.Request, service: str, timeout_s: float) -> GenerateGrasps.Response | int:
    with ros_context(None) as context:
        node = rclpy.create_node("service_call", context=context, start_parameter_services=False)
        client = node.create_client(GenerateGrasps, service)
        spin = BackgroundSpin(node, "service_call_spin")
        try:
            if not client.wait_for_service(timeout_sec=timeout_s):
                return NO_SERVICE
            time.sleep(MATCH_SETTLE_S)
            done = threading.Event()
            future = client.call_async(request)
            future.add_done_callback(lambda _: done.set())
            if done.wait(timeout_s):
                return future.result()
            client.remove_pending_request(future)
            return NO_RESPONSE
        finally:
            spin.close()
            node.destroy_client(client)
            node.destroy_node()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("request", type=Path, help="the request, CDR (rclpy.serialization.serialize_message)")
    parser.add_argument("response", type=Path, help="where the response goes, CDR")
    parser.add_argument("--service", default=SERVICE)
    parser.add_argument("--timeout", type=float, default=10.0, help="seconds for the service to appear, and for the response")
    args = parser.parse_args(argv)
    request = deserialize_message(args.request.read_bytes(), GenerateGrasps.Request)
    result = call_once(request, args.service, args.timeout)
    if isinstance(result, int):
        print(f"{args.service}: {'never appeared' if result == NO_SERVICE else 'no response'} "
              f"within {args.timeout} s", file=sys.stderr)
        return result
    args.response.write_bytes(serialize_message(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
