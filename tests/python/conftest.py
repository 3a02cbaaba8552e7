"""Shared pytest fixtures for tests/python.

ROS-side fixtures import rclpy lazily, so tests that only need numpy (test_synth.py) run without the
ROS environment. The ROS tests need install/setup_env.bash sourced (launch_scripts/setup_env.sh
writes it); without it they fail with that hint rather than skip, so a broken setup is never green.

Every node a test starts runs on a ROS_DOMAIN_ID of its own and is always stopped (SIGINT, then
SIGKILL) by the fixture's finalizer; a failing test prints the node's log.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.util
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
HARNESS_DIR = REPO / "tests" / "harness"
HO3D_MINI = REPO / "tests" / "fixtures" / "ho3d_mini"


def load_tool(path: Path):
    """A tool script of the repository (tools/...) as a module, for its tests."""
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def installed_type_hashes(package: str, name: str, kind: str = "msg") -> dict[str, str]:
    """The RIHS01 type hashes rosidl wrote for PKG/KIND/NAME (and the types it uses), read from the
    install prefix the package was imported from (install/PKG, or a ROS install's)."""
    module = importlib.import_module(package)
    prefix = Path(module.__file__).resolve().parents[4]  # PREFIX/lib/pythonX.Y/site-packages/PKG
    path = prefix / "share" / package / kind / f"{name}.json"
    return {h["type_name"]: h["hash_string"] for h in json.loads(path.read_text())["type_hashes"]}


@contextlib.contextmanager
def bag_recording(bag_dir: Path, domain_id: int, *extra: str):
    """`launch_scripts/bag.sh record bag_dir` on the domain for the body of the `with`, then
    stopped with Ctrl-C as a user would; asserts it exited cleanly and returns the bag's
    metadata.yaml in the yielded dict under "meta"."""
    import yaml
    recorder = subprocess.Popen([str(REPO / "launch_scripts" / "bag.sh"), "record", str(bag_dir), *extra],
                                env=dict(os.environ, ROS_DOMAIN_ID=str(domain_id)),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out: dict = {}
    try:
        yield out
        recorder.send_signal(signal.SIGINT)
        _, stderr = recorder.communicate(timeout=30)
    finally:
        if recorder.poll() is None:
            recorder.kill()
            recorder.wait()
    assert recorder.returncode == 0, stderr
    out["meta"] = yaml.safe_load((bag_dir / "metadata.yaml").read_text())["rosbag2_bagfile_information"]


def _ros_import_hint(err: Exception) -> str:
    return (f"the ROS 2 environment is not loaded ({err}); run launch_scripts/setup_env.sh and "
            "`source install/setup_env.bash` before pytest")


@pytest.fixture(scope="session")
def ros_available():
    """Fails (not skips) when rclpy or grasp_pose_msgs cannot be imported."""
    try:
        import grasp_pose_msgs.msg  # noqa: F401
        import rclpy  # noqa: F401
    except ImportError as err:
        pytest.fail(_ros_import_hint(err), pytrace=False)
    return True


@pytest.fixture
def domain_id(ros_available):
    """A ROS_DOMAIN_ID no other harness process on this machine uses while the test runs."""
    from grasp_harness.env import lease_domain
    lease = lease_domain()
    yield lease.domain_id
    lease.release()


@pytest.fixture
def ros_context(domain_id):
    """An rclpy context of the test's own on the test's domain."""
    from grasp_harness.env import ros_context as make_context
    with make_context(domain_id) as context:
        yield context


@pytest.fixture(scope="session")
def node_binary():
    """target/release/grasp_pose_gen, which must have been built (cargo build --release)."""
    from grasp_harness.env import NODE_BINARY
    if not NODE_BINARY.exists():
        pytest.fail(f"{NODE_BINARY} is missing: run `cargo build --release` first", pytrace=False)
    return NODE_BINARY


@pytest.fixture(scope="session")
def default_model():
    from grasp_harness.env import DEFAULT_MODEL
    if not (DEFAULT_MODEL / "config.json").exists():
        pytest.fail(f"the shipped default model {DEFAULT_MODEL} is missing", pytrace=False)
    return DEFAULT_MODEL


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    setattr(item, f"rep_{report.when}", report)


@pytest.fixture
def start_node(request, domain_id, node_binary, tmp_path):
    """start_node(params=None, ros_args=(), command=None, domain=None) -> NodeProcess.

    Starts the grasp node (default: the release binary with params/grasp_pose_gen.yaml) on the
    test's domain; every node started is stopped at the end of the test, whatever happens.
    """
    from grasp_harness.env import DEFAULT_MODEL, NodeProcess, node_command
    started = []

    def start(params: dict | None = None, ros_args=(), command=None, domain=None):
        # the model named explicitly, so GRASP_MODEL can point the suite at another one
        cmd = node_command(command, {"model_path": str(DEFAULT_MODEL), **(params or {})},
                           list(ros_args))
        log = tmp_path / f"node{len(started)}.log"
        node = NodeProcess(cmd, domain_id if domain is None else domain, log)
        started.append(node)
        return node

    yield start
    failed = getattr(request.node, "rep_call", None) is not None and request.node.rep_call.failed
    for node in started:
        code = node.stop()
        if failed:
            print(f"\n--- node {' '.join(node.command)} (exit {code}) log tail ---\n"
                  f"{node.log_text()}", file=sys.stderr)


@pytest.fixture
def client_factory(ros_context):
    """client(namespace='', qos=None) -> GraspClient on the test's context; closed after."""
    from grasp_harness.client import GraspClient
    made = []

    def make(namespace: str = "", qos=None):
        client = GraspClient(ros_context, namespace=namespace, qos=qos)
        made.append(client)
        return client

    yield make
    for client in made:
        client.close()


@pytest.fixture
def planner_factory(ros_context):
    """planner(namespace='', node_name='planner_client') -> PlannerClient on the test's context
    (detections and TF out, answers in, the service); closed after."""
    from grasp_harness.planner import PlannerClient
    made = []

    def make(namespace: str = "", node_name: str = "planner_client"):
        client = PlannerClient(ros_context, namespace=namespace, node_name=node_name)
        made.append(client)
        return client

    yield make
    for client in made:
        client.close()


@pytest.fixture(scope="session")
def ho3d_mini_frames(ros_available):
    """The committed synthetic HO-3D fixture's annotated frames (270)."""
    from grasp_harness.ho3d import read_frames
    return read_frames(HO3D_MINI).frames


def pytest_configure(config):
    # nodes and harness subprocesses inherit this: Fast DDS keeps discovery on loopback
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    # rosidl's parser (lark) imports modules Python 3.11 deprecates; not ours to fix
    for module in ("sre_parse", "sre_constants"):
        config.addinivalue_line("filterwarnings",
                                f"ignore:module '{module}' is deprecated:DeprecationWarning")
