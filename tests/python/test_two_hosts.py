"""The node and a planner on two hosts: two network namespaces of this machine joined by a veth pair
(198.51.100.1 and .2, a documentation range, MTU 1500, a multicast route on the link and nothing
else reachable). The node runs in one with its default discovery (the whole subnet, multicast); the
planner (grasp_harness.remote_checks) in the other. Needs root and `ip netns`; with loss, nftables.
Elsewhere the test is skipped with the reason."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import uuid

import pytest

NODE_ADDRESS, PLANNER_ADDRESS = "198.51.100.1", "198.51.100.2"
K = 16
# 2 % of UDP datagrams, each way (netem would do it where the kernel has it); counted
LOSS_RULE = "meta l4proto udp numgen random mod 50 == 0 counter drop"
# above the 3 s HEARTBEAT period of rclpy's (Fast DDS) writers, which paces the repair of a loss
SYNC_TIMEOUT_S = 8.0


def _why_not() -> str | None:
    if os.geteuid() != 0:
        return "needs root to make network namespaces"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    probe = f"gpg-probe-{os.getpid()}"
    made = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if made.returncode != 0:
        return f"`ip netns add` fails here: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


def _ip(*args: str, ns: str | None = None) -> None:
    command = (["ip", "netns", "exec", ns] if ns else []) + list(args)
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)}: {done.stderr.strip()}")


def _make_hosts(multicast: bool):
    """(node namespace, planner namespace), joined; without `multicast`, no multicast route and
    every multicast datagram dropped on the way out (needs nft). Both deleted afterwards, whatever
    happened."""
    reason = _why_not()
    if reason:
        pytest.skip(f"two-host test skipped: {reason}")
    if not multicast and shutil.which("nft") is None:
        pytest.skip("two-host test skipped: no nft (apt-get install nftables) to block multicast")
    tag = uuid.uuid4().hex[:6]
    node_ns, planner_ns = f"gpg-node-{tag}", f"gpg-plan-{tag}"
    made = []
    try:
        for ns in (node_ns, planner_ns):
            _ip("ip", "netns", "add", ns)
            made.append(ns)
        _ip("ip", "link", "add", f"veth-{tag}-n", "netns", node_ns, "type", "veth",
            "peer", "name", f"veth-{tag}-p", "netns", planner_ns)
        for ns, dev, address in ((node_ns, f"veth-{tag}-n", NODE_ADDRESS),
                                 (planner_ns, f"veth-{tag}-p", PLANNER_ADDRESS)):
            _ip("ip", "link", "set", "lo", "up", ns=ns)
            _ip("ip", "link", "set", dev, "mtu", "1500", "up", ns=ns)
            _ip("ip", "addr", "add", f"{address}/24", "dev", dev, ns=ns)
            if multicast:
                _ip("ip", "route", "add", "224.0.0.0/4", "dev", dev, ns=ns)
            else:
                _ip("nft", "add", "table", "inet", "nomc", ns=ns)
                _ip("nft", "add", "chain", "inet", "nomc", "output", "{ type filter hook output priority 0 ; }", ns=ns)
                _ip("nft", "add", "rule", "inet", "nomc", "output", "ip", "daddr", "224.0.0.0/4", "counter", "drop",
                    ns=ns)
        yield node_ns, planner_ns
    finally:
        for ns in made:  # deleting a namespace deletes its end of the veth pair, and so the pair
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


@pytest.fixture
def two_hosts():
    yield from _make_hosts(multicast=True)


@pytest.fixture
def two_hosts_without_multicast():
    yield from _make_hosts(multicast=False)


def _rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as status:
        return next(int(line.split()[1]) for line in status if line.startswith("VmRSS:"))


class _Lines:
    """The JSON lines a process writes on stdout, read by a thread of their own so that a wait can
    time out (its other output is rclpy's logging, on stderr)."""

    def __init__(self, process):
        import queue
        import threading
        self._queue = queue.Queue()
        self._process = process
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self):
        for line in self._process.stdout:
            if line.startswith("{"):
                self._queue.put(json.loads(line))
        self._queue.put(None)

    def next(self, what: str, timeout_s: float) -> dict:
        import queue
        try:
            got = self._queue.get(timeout=timeout_s)
        except queue.Empty:
            raise AssertionError(f"no {what} from the planner within {timeout_s} s") from None
        if got is None:
            raise AssertionError(f"the planner process ended before {what} (exit {self._process.wait()})")
        return got


def test_node_and_planner_on_two_hosts_with_and_without_loss(two_hosts, start_node, domain_id, monkeypatch,
                                                              tmp_path):
    node_ns, planner_ns = two_hosts
    if shutil.which("nft") is None:
        pytest.skip("two-host test skipped: no nft (apt-get install nftables) for the loss half")
    # default discovery on both sides: nothing set but the domain
    for name in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS"):
        monkeypatch.delenv(name, raising=False)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
    planner_log = open(tmp_path / "planner.log", "w")
    planner = subprocess.Popen(["ip", "netns", "exec", planner_ns, sys.executable, "-m", "grasp_harness.remote_checks",
                                "--k", str(K)], env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                               stderr=planner_log, text=True)
    lines = _Lines(planner)
    try:
        assert lines.next("ready", 60.0) == {"ready": True}
        from grasp_harness.env import NODE_BINARY, PARAMS_FILE
        node = start_node(command=["ip", "netns", "exec", node_ns, str(NODE_BINARY), "node", "--ros-args",
                                   "--params-file", str(PARAMS_FILE)],
                          params={"num_samples": K, "target_frame": "base_link", "stats_period": 5.0,
                                  # on a lossy link a lost datagram is repaired at the writer's next
                                  # HEARTBEAT (Fast DDS: every 3 s), and the topic's later samples wait
                                  # for it: a pose may wait that long for its box (README)
                                  "sync_timeout": SYNC_TIMEOUT_S, "queue_size": 1024})
        basic = lines.next("the first round", 180.0)
        assert basic["phase"] == "basic"
        assert basic["failures"] == [], (basic, node.log_text())
        assert node.alive()

        _ip("nft", "add", "table", "inet", "loss", ns=planner_ns)
        for hook in ("input", "output"):
            _ip("nft", "add", "chain", "inet", "loss", hook,
                f"{{ type filter hook {hook} priority 0 ; }}", ns=planner_ns)
            _ip("nft", "add", "rule", "inet", "loss", hook, *LOSS_RULE.split(), ns=planner_ns)
        rss = [_rss_kb(node.pid)]
        planner.stdin.write("go\n")
        planner.stdin.flush()
        # sampled while the lossy round runs, from this (host) namespace: the pid namespace is shared
        import threading
        done = threading.Event()

        def sample():
            while not done.wait(1.0):
                if node.alive():
                    rss.append(_rss_kb(node.pid))

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        try:
            loss = lines.next("the lossy round", 600.0)
        finally:
            done.set()
            sampler.join()
        dropped = subprocess.run(["ip", "netns", "exec", planner_ns, "nft", "list", "table", "inet", "loss"],
                                 capture_output=True, text=True).stdout
        assert loss["phase"] == "loss"
        assert loss["failures"] == [], (loss, node.log_text())
        assert node.alive()
        print(f"\ntwo hosts: basic {json.dumps(basic['service'])}; with loss {json.dumps(loss['service'])}; "
              f"node RSS {rss[0] // 1024} -> max {max(rss) // 1024} MB over {len(rss)} samples", file=sys.stderr)
        import re
        counted = [int(n) for n in re.findall(r"counter packets (\d+)", dropped)]
        assert len(counted) == 2 and all(n > 0 for n in counted), dropped
        # bounded: the second half of the lossy round holds no more than the first half's peak
        # plus a margin (RustDDS keeps about 6 s of a reliable writer's output between clean-ups)
        half = len(rss) // 2
        assert len(rss) >= 6, rss
        assert max(rss[half:]) <= max(rss[:half]) + 16 * 1024, rss
        assert planner.wait(timeout=60) == 0, (tmp_path / "planner.log").read_text()[-4000:]
    finally:
        if planner.poll() is None:
            planner.kill()
            planner.wait()
        planner_log.close()


def test_without_multicast_a_planner_that_names_the_node_host_gets_answers(two_hosts_without_multicast, start_node,
                                                                           domain_id, monkeypatch, tmp_path,
                                                                           ho3d_mini_frames):
    """No multicast on the link at all. RustDDS (so the node) has no list of static peers, but it
    answers the participants that announce themselves to it: an rclpy planner with
    ROS_STATIC_PEERS=<the node's address> discovers the node and gets a 10 x 16 answer; without it
    the service never appears."""
    from grasp_pose_msgs.srv import GenerateGrasps
    from rclpy.serialization import deserialize_message, serialize_message
    node_ns, planner_ns = two_hosts_without_multicast
    for name in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOCALHOST_ONLY", "ROS_STATIC_PEERS"):
        monkeypatch.delenv(name, raising=False)
    from grasp_harness.env import NODE_BINARY, PARAMS_FILE
    from grasp_harness.planner import detection_array, detection_from_frame
    node = start_node(command=["ip", "netns", "exec", node_ns, str(NODE_BINARY), "node", "--ros-args",
                               "--params-file", str(PARAMS_FILE)], params={"num_samples": K})
    request = GenerateGrasps.Request(detections=detection_array(
        [detection_from_frame(f, f"det{i}", "opengl") for i, f in enumerate(ho3d_mini_frames[30:40])],
        5_000_000_000, "camera"), num_samples=K)
    request_file, response_file = tmp_path / "request.cdr", tmp_path / "response.cdr"
    request_file.write_bytes(serialize_message(request))

    def call(extra_env: dict, timeout_s: float) -> subprocess.CompletedProcess:
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), **extra_env)
        return subprocess.run(["ip", "netns", "exec", planner_ns, sys.executable, "-m", "grasp_harness.service_call",
                               str(request_file), str(response_file), "--timeout", str(timeout_s)],
                              env=env, capture_output=True, text=True, timeout=4 * timeout_s)

    unseen = call({}, 10.0)
    assert unseen.returncode == 3, f"without multicast or peers the service should not appear ({unseen.returncode})"
    named = call({"ROS_STATIC_PEERS": NODE_ADDRESS}, 30.0)
    assert named.returncode == 0, (named.returncode, named.stderr[-2000:], node.log_text())
    response = deserialize_message(response_file.read_bytes(), GenerateGrasps.Response)
    assert response.success and [len(o.grasps) for o in response.grasps.objects] == [K] * 10
    assert node.alive()
