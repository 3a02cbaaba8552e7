"""generate_grasps from rclpy at every size, with Fast DDS as it comes: responses of one datagram and
of many fragments (RustDDS fragments anything above the smallest path MTU the client advertises,
about 1.35 KB here), several clients at once, and a client that goes away in the middle of a call.
Each test runs its own node on a fresh domain."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

CONNECT_TIMEOUT_S = 60.0
ANSWER_TIMEOUT_S = 20.0
# one datagram of the host's interface: what a response must exceed to travel in fragments
ONE_DATAGRAM = 1_400


def _detections(frames, stamp_ns: int):
    from grasp_harness.planner import detection_array, detection_from_frame
    return detection_array([detection_from_frame(f, f"det{i}", "opengl", class_id=f.obj_name)
                            for i, f in enumerate(frames)], stamp_ns, "camera")


def _ready_planner(start_node, planner_factory, params=None):
    from grasp_harness.env import wait_until
    node = start_node({"seed": 3, **(params or {})})
    planner = planner_factory()
    assert wait_until(lambda: planner.service.service_is_ready() or not node.alive(), CONNECT_TIMEOUT_S), \
        "the generate_grasps service never appeared"
    assert node.alive(), node.log_text()
    # rclpy sees the service once its request writer matched the node's reader; the node's response
    # writer matches rclpy's reader a little later, and a response sent before that is lost
    time.sleep(2.0)
    return node, planner


def _check_response(response, objects: int, k: int) -> int:
    """Asserts `objects` answered objects of `k` grasps each; returns the response's CDR size."""
    from rclpy.serialization import serialize_message
    assert response is not None, "no response reached the rclpy client"
    assert response.success, response.message
    assert [o.detection_id for o in response.grasps.objects] == [f"det{i}" for i in range(objects)]
    assert [len(o.grasps) for o in response.grasps.objects] == [k] * objects
    for obj in response.grasps.objects:
        assert sorted(g.sample_index for g in obj.grasps) == list(range(k))
    return len(serialize_message(response))


# 1 x 1024: num_samples at its most (MAX_NUM_SAMPLES), about 1 MB of response; the node takes any
# number of detections
SIZES = [(1, 1), (1, 16), (10, 16), (1, 1024)]


@pytest.mark.parametrize("objects,k", SIZES)
def test_every_size_reaches_an_rclpy_client(start_node, planner_factory, ho3d_mini_frames, objects, k):
    """In this process, on the harness's discovery range (LOCALHOST: RustDDS sends in datagrams of
    up to 64 KB there, so 10 x 16 and 1 x 1,024 travel in fragments); the same client calls again."""
    from grasp_pose_msgs.srv import GenerateGrasps
    node, planner = _ready_planner(start_node, planner_factory)
    request = GenerateGrasps.Request(detections=_detections(ho3d_mini_frames[30:30 + objects], 41_000_000_000),
                                     num_samples=k)
    size = _check_response(planner.call(request, ANSWER_TIMEOUT_S), objects, k)
    if (objects, k) != (1, 1):
        assert size > ONE_DATAGRAM, "the response fits one datagram: fragments untested"
    # the next call on the same client is served as well
    again = planner.call(GenerateGrasps.Request(detections=_detections(ho3d_mini_frames[40:41], 41_000_000_001),
                                                num_samples=16), ANSWER_TIMEOUT_S)
    _check_response(again, 1, 16)
    assert node.alive()


def _default_dds_env(domain_id: int) -> dict[str, str]:
    """The environment of a user's shell: no discovery range (so the whole subnet), no Fast DDS
    profile."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY", "FASTRTPS_DEFAULT_PROFILES_FILE",
                        "FASTDDS_DEFAULT_PROFILES_FILE", "ROS_STATIC_PEERS")}
    env["ROS_DOMAIN_ID"] = str(domain_id)
    return env


@pytest.mark.parametrize("objects,k", SIZES)
def test_a_client_with_default_settings_gets_every_size(start_node, domain_id, tmp_path, monkeypatch,
                                                        ho3d_mini_frames, objects, k):
    """Node and client as a user starts them, nothing set but the domain (no profile file, no
    discovery range: the host's interface, datagrams of about 1.4 KB), every size."""
    from grasp_pose_msgs.srv import GenerateGrasps
    from rclpy.serialization import deserialize_message, serialize_message
    env = _default_dds_env(domain_id)
    for name in set(os.environ) - set(env):
        monkeypatch.delenv(name)  # the node inherits this process's environment
    node = start_node({"num_samples": 16, "seed": 3})
    request = GenerateGrasps.Request(detections=_detections(ho3d_mini_frames[30:30 + objects], 42_000_000_000),
                                     num_samples=k)
    request_file, response_file = tmp_path / "request.cdr", tmp_path / "response.cdr"
    request_file.write_bytes(serialize_message(request))
    done = subprocess.run([sys.executable, "-m", "grasp_harness.service_call", str(request_file),
                           str(response_file), "--timeout", str(CONNECT_TIMEOUT_S)],
                          env=env, capture_output=True, text=True, timeout=3 * CONNECT_TIMEOUT_S)
    assert node.alive(), node.log_text()
    assert done.returncode == 0, done.stderr
    response = deserialize_message(response_file.read_bytes(), GenerateGrasps.Response)
    size = _check_response(response, objects, k)
    if (objects, k) != (1, 1):
        assert size > ONE_DATAGRAM, "the response fits one datagram: fragments untested"


def test_several_clients_get_large_responses_at_once(start_node, planner_factory, ho3d_mini_frames):
    """Three clients, each asking 10 x 16 with seeds of its own, all in flight together: every
    response reaches the client that asked and equals the answer to the same request asked alone."""
    from concurrent.futures import ThreadPoolExecutor

    import numpy as np
    from grasp_pose_msgs.srv import GenerateGrasps
    frames = ho3d_mini_frames[50:60]
    node, first = _ready_planner(start_node, planner_factory, {"num_samples": 16})
    clients = [first] + [planner_factory(node_name=f"planner_client_{i}") for i in (1, 2)]
    for c in clients[1:]:
        assert c.service.wait_for_service(timeout_sec=CONNECT_TIMEOUT_S)
    time.sleep(2.0)

    def request(seed: int):
        return GenerateGrasps.Request(detections=_detections(frames, 43_000_000_000), use_seed=True, seed=seed)

    def joints(response):
        return np.array([[[p.x, p.y, p.z] for p in g.joints] for o in response.grasps.objects for g in o.grasps])

    alone = {}
    for seed in range(3):
        alone[seed] = first.call(request(seed), ANSWER_TIMEOUT_S)
        _check_response(alone[seed], 10, 16)

    def ask(index: int):
        return [(seed, clients[index].call(request(seed), ANSWER_TIMEOUT_S)) for seed in (index, (index + 1) % 3) * 2]

    with ThreadPoolExecutor(len(clients)) as pool:
        answers = [a for per_client in pool.map(ask, range(len(clients))) for a in per_client]
    assert len(answers) == 12
    for seed, response in answers:
        _check_response(response, 10, 16)
        np.testing.assert_array_equal(joints(response), joints(alone[seed]))
    assert node.alive()


LEAVER = """
import sys, time
import rclpy
from grasp_pose_msgs.srv import GenerateGrasps
from rclpy.serialization import deserialize_message
from grasp_harness.env import ros_context
from grasp_harness.planner import SERVICE
from grasp_harness.spinning import BackgroundSpin
with ros_context(None) as context:
    node = rclpy.create_node("leaving_client", context=context, start_parameter_services=False)
    client = node.create_client(GenerateGrasps, SERVICE)
    spin = BackgroundSpin(node, "leaving_client_spin")
    assert client.wait_for_service(timeout_sec=60.0)
    time.sleep(2.0)
    request = deserialize_message(open(sys.argv[1], "rb").read(), GenerateGrasps.Request)
    client.call_async(request)
    print("sent", flush=True)
    time.sleep(600)
"""


def test_a_client_that_leaves_mid_call_harms_nobody(start_node, planner_factory, domain_id, tmp_path,
                                                    ho3d_mini_frames):
    """A client process asks for 4 x 256 grasps (a second or more of work, about 1 MB of response)
    and is killed as soon as it has sent the request: another client's calls before, and while the
    node works on and sends that response, are all answered, those after it at once, and the node
    stays up. (Every client of the service receives every response and keeps its own, so a large
    response delays the next ones of all clients while it travels: README, "Known limits".)"""
    from grasp_pose_msgs.srv import GenerateGrasps
    from rclpy.serialization import serialize_message
    node, planner = _ready_planner(start_node, planner_factory, {"num_samples": 16})
    small = GenerateGrasps.Request(detections=_detections(ho3d_mini_frames[60:62], 44_000_000_000), num_samples=0)
    _check_response(planner.call(small, ANSWER_TIMEOUT_S), 2, 16)

    big = GenerateGrasps.Request(detections=_detections(ho3d_mini_frames[62:66], 44_000_000_001), num_samples=256)
    request_file = tmp_path / "big.cdr"
    request_file.write_bytes(serialize_message(big))
    leaver = subprocess.Popen([sys.executable, "-c", LEAVER, str(request_file)],
                              env=dict(os.environ, ROS_DOMAIN_ID=str(domain_id)),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = leaver.stdout.readline()
        assert line.strip() == "sent", leaver.stderr.read() if leaver.poll() is not None else line
        leaver.kill()
        leaver.wait(timeout=10)
    finally:
        if leaver.poll() is None:
            leaver.kill()
            leaver.wait()
    for i in range(6):
        request = GenerateGrasps.Request(detections=_detections(ho3d_mini_frames[60:62], 44_000_000_010 + i),
                                         num_samples=0)
        started = time.monotonic()
        response = planner.call(request, ANSWER_TIMEOUT_S)
        assert response is not None, \
            f"call {i} after the client left: no response in {time.monotonic() - started:.1f} s\n{node.log_text()}"
        _check_response(response, 2, 16)
        if i > 0:  # the first may wait for the large response ahead of it
            assert time.monotonic() - started < 2.0, f"call {i}: {time.monotonic() - started:.1f} s"
    assert node.alive(), node.log_text()
