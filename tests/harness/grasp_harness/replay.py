"""Replaying HO-3D frames through the node and scoring what it answers.

Each annotated frame becomes a geometry_msgs/PoseStamped (objTrans, objRot as a quaternion) on
object/pose and a grasp_pose_msgs/ObjectBox (objCorners3D, objName) on object/box, both with one
stamp; answers on grasp/hands are matched to frames by that stamp.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from pathlib import Path

from .client import GraspClient, make_qos
from .env import OUT_DIR, NodeProcess, lease_domain, node_command, ros_context
from .geometry import check_convention
from .ho3d import Frame
from .messages import frame_to_messages, grasps_from_message
from .report import FrameResult, check_answer, summarise

VIDEO_FPS = 30
# Video stamps, exactly as the node's `eval` draws its latents for them (sampler::video_stamp):
# the s-th sequence in name order starts at (s + 1) * 1000 s, frame i is i // 30 s and
# (i % 30) * 1e9 // 30 ns after that. The node seeds each answer by (seed, stamp), so a replay
# with these stamps gets the very samples eval scores. Frames go out in stamp order, since the
# node rejects a stamp older than the last one it saw.
SEQUENCE_SPACING_S = 1000
FRAME_IDS = {"opengl": "ho3d_camera", "optical": "ho3d_camera_optical"}


@dataclass
class ReplaySettings:
    k: int = 16
    convention: str = "opengl"
    stamp: str = "video"  # video | clock
    rate_hz: float | None = None  # None: as fast as answered
    timeout_s: float = 10.0  # for each answer (as fast as answered) and for the stragglers at the end
    frame_id: str | None = None

    def resolved_frame_id(self) -> str:
        return self.frame_id or FRAME_IDS[self.convention]

    def as_dict(self) -> dict:
        return {"k": self.k, "convention": self.convention, "stamp": self.stamp,
                "rate_hz": self.rate_hz, "mode": "rate" if self.rate_hz else "as_fast_as_answered",
                "frame_id": self.resolved_frame_id()}


@dataclass
class NodeSettings:
    """How to get a node: start one (command base + parameters) or use one already running."""

    command_base: list[str] | None = None  # None: target/release/grasp_pose_gen node + params file
    params: dict = field(default_factory=dict)
    extra_ros_args: list[str] = field(default_factory=list)
    use_running: bool = False
    domain_id: int | None = None  # with use_running: None means ROS_DOMAIN_ID (or 0)
    namespace: str = ""
    log_path: Path = OUT_DIR / "node.log"
    connect_timeout_s: float = 60.0
    qos_reliability: str = "reliable"
    qos_depth: int = 100
    client_name: str = "grasp_harness"  # our rclpy node's name (one per node a process talks to)
    client_answers: str = "hands"  # what the client subscribes as answers (client.ANSWER_TOPICS)


def video_stamps(frames: list[Frame]) -> list[int]:
    """Stamps in ns of `frames`: 30 fps within a sequence, sequences 1000 s apart in name order."""
    ordinal = {seq: i for i, seq in enumerate(sorted({f.sequence for f in frames}))}
    stamps = []
    for f in frames:
        sec = SEQUENCE_SPACING_S * (ordinal[f.sequence] + 1) + f.index // VIDEO_FPS
        nanosec = (f.index % VIDEO_FPS) * 1_000_000_000 // VIDEO_FPS
        stamps.append(sec * 1_000_000_000 + nanosec)
    return stamps


def in_stamp_order(frames: list[Frame]) -> list[Frame]:
    """`frames` sorted by their video stamp (by sequence name, then frame number)."""
    stamps = video_stamps(frames)
    return [f for _, f in sorted(zip(stamps, frames), key=lambda pair: pair[0])]


class ClockStamps:
    """Wall-clock stamps, strictly increasing even when two frames go out in one nanosecond."""

    def __init__(self):
        self.last = 0

    def next(self) -> int:
        self.last = max(time.time_ns(), self.last + 1)
        return self.last


def publish_frames(client: GraspClient, frames: list[Frame], settings: ReplaySettings,
                   node: NodeProcess | None = None) -> list[FrameResult]:
    """Publishes every frame (paced by rate, or each after the previous answer) and collects."""
    check_convention(settings.convention)
    frame_id = settings.resolved_frame_id()
    if settings.stamp == "video":
        frames = in_stamp_order(frames)
    planned = video_stamps(frames) if settings.stamp == "video" else None
    clock = ClockStamps()
    results: list[FrameResult] = []
    period_ns = int(1e9 / settings.rate_hz) if settings.rate_hz else None
    next_ns = time.perf_counter_ns()
    for i, frame in enumerate(frames):
        if node is not None and not node.alive():
            raise RuntimeError(f"the node exited with code {node.process.returncode} after "
                               f"{len(results)} frames; its log:\n{node.log_text()}")
        stamp = planned[i] if planned is not None else clock.next()
        pose, box = frame_to_messages(frame, stamp, frame_id, settings.convention)
        if period_ns is not None:
            _sleep_until(next_ns)
            next_ns += period_ns
        sent = client.publish_pair(pose, box)
        results.append(FrameResult(frame=frame, stamp_ns=stamp, sent_ns=sent))
        if period_ns is None:
            client.wait_for_answer(stamp, settings.timeout_s)
    client.wait_for_stamps({r.stamp_ns for r in results}, settings.timeout_s)
    _attach_answers(client, results, settings, frame_id)
    return results


def _sleep_until(deadline_ns: int) -> None:
    left = (deadline_ns - time.perf_counter_ns()) / 1e9
    if left > 0:
        time.sleep(left)


def _attach_answers(client: GraspClient, results: list[FrameResult], settings: ReplaySettings,
                    frame_id: str) -> None:
    for r in results:
        answers = client.answers_for(r.stamp_ns)
        if not answers:
            continue
        first = answers[0]
        r.received_ns = first.received_ns
        try:
            r.grasps = grasps_from_message(first.message, settings.convention)
        except ValueError as err:
            r.problem = f"unreadable answer ({err})"
            continue
        r.problem = check_answer(r, settings.k, frame_id)
        if r.problem is None and len(answers) > 1:
            r.problem = f"{len(answers)} answers for one stamp"


def unexpected_answers(client: GraspClient, results: list[FrameResult]) -> int:
    """Answers whose stamp matches no frame that was sent."""
    sent = {r.stamp_ns for r in results}
    return sum(len(v) for stamp, v in client.all_answers().items() if stamp not in sent)


@contextlib.contextmanager
def connected_client(node_settings: NodeSettings, k: int, convention: str):
    """A GraspClient connected to a grasp node (started here on a fresh domain unless told to use a
    running one); yields (client, node process or None). Always stops the node it started."""
    lease = None
    node = None
    try:
        if node_settings.use_running:
            domain_id = node_settings.domain_id
        else:
            lease = lease_domain()
            domain_id = lease.domain_id
            params = {"num_samples": k, "input_convention": convention, **node_settings.params}
            ros_args = list(node_settings.extra_ros_args)
            if node_settings.namespace:
                ros_args += ["-r", f"__ns:={node_settings.namespace}"]
            command = node_command(node_settings.command_base, params, ros_args)
            node = NodeProcess(command, domain_id, node_settings.log_path)
        with ros_context(domain_id) as context:
            client = GraspClient(context, namespace=node_settings.namespace,
                                 qos=make_qos(node_settings.qos_reliability, node_settings.qos_depth),
                                 node_name=node_settings.client_name, answers=node_settings.client_answers)
            try:
                client.wait_for_node(node_settings.connect_timeout_s, node)
                yield client, node
            finally:
                client.close()
    finally:
        if node is not None:
            node.stop()
        if lease is not None:
            lease.release()


def replay(frames: list[Frame], settings: ReplaySettings, node_settings: NodeSettings):
    """One replay: returns (results, extra report fields)."""
    with connected_client(node_settings, settings.k, settings.convention) as (client, node):
        started = time.perf_counter()
        results = publish_frames(client, frames, settings, node)
        elapsed = time.perf_counter() - started
        extra = {"unexpected": unexpected_answers(client, results),
                 "elapsed_s": round(elapsed, 3),
                 "achieved_rate_hz": round(len(results) / elapsed, 1) if elapsed > 0 else None}
    if node is not None:
        extra["node_exit_code"] = node.exit_code
        extra["node_log"] = str(node.log_path)
    return results, extra


# Rates tried by the latency sweep, in pairs per second; it stops at the first with answers missing.
SWEEP_RATES_HZ = (10, 20, 50, 100, 200, 500, 1000, 2000, 5000)
SWEEP_SECONDS_PER_RATE = 2.0
# Pairs sent and not scored before a latency probe (first answers pay for lazy set-up on both ends).
WARM_UP_PAIRS = 20


def _cycled(frames: list[Frame], n: int) -> list[Frame]:
    return [frames[i % len(frames)] for i in range(n)]


def probe_settings(k: int, base: ReplaySettings, rate_hz: float | None = None) -> ReplaySettings:
    """`base` with clock stamps, which stay unique over the node's life however often it is probed;
    rate None: one pair in flight at a time."""
    return ReplaySettings(k=k, convention=base.convention, stamp="clock", rate_hz=rate_hz,
                          timeout_s=base.timeout_s, frame_id=base.frame_id)


def probe(client: GraspClient, frames: list[Frame], n: int, settings: ReplaySettings,
          node: NodeProcess | None = None) -> list[FrameResult]:
    """`n` pairs of `frames` (cycled), paced as `settings` says; the latency probe's one loop."""
    return publish_frames(client, _cycled(frames, n), settings, node)


def latency_sweep(frames: list[Frame], base: ReplaySettings, node_settings: NodeSettings,
                  ks: tuple[int, ...] = (1, 16), latency_frames: int = 200) -> dict:
    """For each K: p50/p99 latency with one pair in flight at a time, then rates stepped up until
    answers go missing."""
    figures = {}
    for k in ks:
        settings = probe_settings(k, base)
        with connected_client(node_settings, k, settings.convention) as (client, node):
            probe(client, frames, WARM_UP_PAIRS, settings, node)
            serial = summarise_latency(probe(client, frames, latency_frames, settings, node))
            steps = []
            for rate in SWEEP_RATES_HZ:
                n = max(30, int(rate * SWEEP_SECONDS_PER_RATE))
                started = time.perf_counter()
                results = probe(client, frames, n, probe_settings(k, base, rate), node)
                publish_s = max(r.sent_ns for r in results) - min(r.sent_ns for r in results)
                step = {"rate_hz": rate, "sent": n, **summarise_latency(results),
                        "achieved_rate_hz": round((n - 1) / (publish_s / 1e9), 1) if publish_s else None,
                        "wall_s": round(time.perf_counter() - started, 2)}
                steps.append(step)
                if step["missing"] > 0 or step["malformed"] > 0:
                    break
        ok = [s["rate_hz"] for s in steps if s["missing"] == 0 and s["malformed"] == 0]
        figures[f"k{k}"] = {"k": k, **serial, "max_rate_hz_no_missing": max(ok) if ok else None,
                            "steps": steps}
    return figures


def summarise_latency(results: list[FrameResult]) -> dict:
    s = summarise(results)
    return {key: s[key] for key in ("latency_ms_p50", "latency_ms_p99", "sent", "answered",
                                    "missing", "malformed")}


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def format_sweep(figures: dict) -> str:
    lines = [f"{'K':>3} {'p50 ms':>8} {'p99 ms':>8} {'max rate, none missing':>24}"]
    for f in figures.values():
        top = "-" if f["max_rate_hz_no_missing"] is None else f"{f['max_rate_hz_no_missing']} Hz"
        lines.append(f"{f['k']:>3} {_ms(f['latency_ms_p50']):>8} {_ms(f['latency_ms_p99']):>8} {top:>24}")
        for s in f["steps"]:
            lines.append(f"      at {s['rate_hz']:>5} Hz (achieved {s['achieved_rate_hz']}): "
                         f"sent {s['sent']}, missing {s['missing']}, "
                         f"p50 {_ms(s['latency_ms_p50'])} ms, p99 {_ms(s['latency_ms_p99'])} ms")
    return "\n".join(lines)
