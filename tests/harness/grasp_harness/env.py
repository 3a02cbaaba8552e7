"""Where things are, fresh ROS domains, rclpy contexts, and the node as a child process."""

from __future__ import annotations

import contextlib
import fcntl
import os
import shlex
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions

# The package is installed editable from tests/harness, so its files stay in the repository.
REPO = Path(os.environ.get("GRASP_REPO") or Path(__file__).resolve().parents[3])
# Where the harness's own outputs (node logs) go by default; ignored by git.
OUT_DIR = REPO / "out" / "harness"
HO3D_MINI = REPO / "tests" / "fixtures" / "ho3d_mini"
# Overridable to test another build, params file or model without touching the repository's.
NODE_BINARY = Path(os.environ.get("GRASP_NODE_BINARY") or REPO / "target" / "release" / "grasp_pose_gen")
PARAMS_FILE = Path(os.environ.get("GRASP_NODE_PARAMS") or REPO / "params" / "grasp_pose_gen.yaml")
DEFAULT_MODEL = Path(os.environ.get("GRASP_MODEL") or REPO / "models" / "default")

# ROS_DOMAIN_IDs whose DDS ports stay inside the range Linux leaves for fixed ports; 0 is left
# alone because it is everybody's default.
USABLE_DOMAIN_IDS = tuple(range(1, 102)) + tuple(range(215, 233))
_LOCK_DIR = Path(tempfile.gettempdir()) / "grasp_harness_domains"
_domain_counter = 0


class DomainLease:
    """A ROS_DOMAIN_ID no other harness process on this machine holds while the lease is open.

    Several test runs (other engineers, CI) may share the machine; a file lock per id keeps their
    nodes from hearing each other.
    """

    def __init__(self, domain_id: int, lock_file):
        self.domain_id = domain_id
        self._lock_file = lock_file

    def release(self) -> None:
        if self._lock_file is not None:
            self._lock_file.close()
            self._lock_file = None

    def __enter__(self) -> "DomainLease":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def lease_domain() -> DomainLease:
    """A fresh domain id, derived from the pid and a counter, skipping ids that are held."""
    global _domain_counter
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    start = (os.getpid() * 7 + _domain_counter) % len(USABLE_DOMAIN_IDS)
    for step in range(len(USABLE_DOMAIN_IDS)):
        domain_id = USABLE_DOMAIN_IDS[(start + step) % len(USABLE_DOMAIN_IDS)]
        lock_file = open(_LOCK_DIR / f"{domain_id}.lock", "w")
        try:
            fcntl.flock(lock_file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            lock_file.close()
            continue
        _domain_counter += step + 1
        return DomainLease(domain_id, lock_file)
    raise RuntimeError(f"all {len(USABLE_DOMAIN_IDS)} ROS domain ids are held by other harness runs")


@contextlib.contextmanager
def ros_context(domain_id: int | None):
    """An rclpy context of its own on `domain_id` (None: ROS_DOMAIN_ID or 0); shut down after."""
    context = Context()
    # args=[]: our own command line is not ROS arguments (rcl would read NAME:=VALUE as a remap)
    rclpy.init(args=[], context=context, domain_id=domain_id,
               signal_handler_options=SignalHandlerOptions.NO)
    try:
        yield context
    finally:
        with contextlib.suppress(Exception):
            context.try_shutdown()


def node_command(base: list[str] | None, params: dict[str, object],
                 extra_ros_args: list[str] = ()) -> list[str]:
    """The node's command line: `base` (default: the release binary with the params file), then
    -p name:=value for each parameter, then `extra_ros_args`."""
    if base is None:
        base = [str(NODE_BINARY), "node", "--ros-args", "--params-file", str(PARAMS_FILE)]
    command = list(base)
    if "--ros-args" not in command:
        command.append("--ros-args")
    for name, value in params.items():
        command += ["-p", f"{name}:={_param_text(value)}"]
    return command + list(extra_ros_args)


def _param_text(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(_param_text(v) for v in value) + "]"
    return str(value)


def parse_node_cmd(text: str | None) -> list[str] | None:
    return shlex.split(text) if text else None


class NodeProcess:
    """The node as a child process on a given domain; stop() always ends it (SIGINT, then SIGKILL).

    Its stdout and stderr go to a log file so a failing test can show what the node said.
    """

    def __init__(self, command: list[str], domain_id: int, log_path: Path, cwd: Path = REPO):
        self.command = command
        self.domain_id = domain_id
        self.log_path = Path(log_path)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id))
        executable = Path(command[0])
        if not executable.exists() and os.sep in command[0]:
            raise FileNotFoundError(f"node binary {executable} does not exist "
                                    "(build it with `cargo build --release`)")
        self._log = open(self.log_path, "wb")
        self.process = subprocess.Popen(command, cwd=cwd, env=env, stdout=self._log,
                                        stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self.exit_code: int | None = None

    @property
    def pid(self) -> int:
        return self.process.pid

    def alive(self) -> bool:
        return self.process.poll() is None

    def log_text(self, tail_chars: int = 4000) -> str:
        if not self._log.closed:
            self._log.flush()
        text = self.log_path.read_text(errors="replace")
        return text[-tail_chars:]

    def stop(self, grace_s: float = 5.0) -> int:
        """SIGINT (the node's clean shutdown), SIGKILL after `grace_s`; returns the exit code."""
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    self.process.kill()
                self.process.wait()
        self.exit_code = self.process.returncode
        if not self._log.closed:
            self._log.close()
        return self.exit_code

    def __enter__(self) -> "NodeProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def wait_until(predicate, timeout_s: float, interval_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(interval_s)
