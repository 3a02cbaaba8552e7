"""The committed golden bag (tests/fixtures/golden_bag/default_model): its metadata.yaml is what
rosbag2 (Jazzy) reads, and replaying its inputs through a fresh node with the shipped default model
reproduces its outputs, with every serving kernel this CPU can run (GRASP_POSE_GEN_KERNEL picks it).
After a change of models/default, regenerate it with tests/fixtures/golden_bag/regenerate.sh.

One golden for every kernel, exact where the kernel fuses multiply and add, with a tolerance where it
does not. Every kernel sums each output as one chain over its inputs in increasing order from the bias
(src/model/kernels/mod.rs); the AVX-512 and AVX2 kernels, and the portable one on aarch64, fuse each
step, so their answers are the recorded ones bit for bit. The portable kernel on x86_64 rounds each
product first: its floats come within about 1e-6 of the recorded ones (5.4e-7 m or rad when measured
on an AMD EPYC), with the same grasps chosen, so it is held to every non-float field exactly and to
FLOAT_TOLERANCE on floats: a tolerance far below anything a user sees (10 micrometres, 1e-5 rad), yet
a wrong medoid or a changed model misses it by orders of magnitude. A second golden per kernel would
double the fixture and its regeneration for no stronger check."""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path

import pytest
import yaml

from conftest import REPO

GOLDEN = REPO / "tests" / "fixtures" / "golden_bag" / "default_model"
TOPICS = {
    "/object/pose": "geometry_msgs/msg/PoseStamped",
    "/object/box": "grasp_pose_msgs/msg/ObjectBox",
    "/grasp/hands": "grasp_pose_msgs/msg/HandGraspArray",
    "/grasp/markers": "visualization_msgs/msg/MarkerArray",
}
# rosbag2 metadata version 9 (Jazzy): the keys of one offered QoS profile
QOS_KEYS = {"history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
            "liveliness_lease_duration", "avoid_ros_namespace_conventions"}
EXTENSIONS = {"mcap": ".mcap", "sqlite3": ".db3"}
# metres and radians, for the kernel that does not fuse multiply and add (see the module docstring)
FLOAT_TOLERANCE = 1e-5


def _cpu_kernels() -> list[str]:
    """The serving kernels this CPU runs, as src/model/kernels/mod.rs's Isa::is_supported decides."""
    kernels = ["portable"]
    if platform.machine() in ("x86_64", "AMD64"):
        flags = next((line.split(":", 1)[1].split() for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("flags")), [])
        if "avx2" in flags and "fma" in flags:
            kernels.insert(0, "avx2")
        if "avx512f" in flags:
            kernels.insert(0, "avx512")
    return kernels


def _fuses(kernel: str) -> bool:
    return kernel != "portable" or platform.machine() in ("aarch64", "arm64")


@pytest.fixture(scope="module")
def metadata():
    path = GOLDEN / "metadata.yaml"
    if not path.exists():
        pytest.fail(f"{path} is missing: run tests/fixtures/golden_bag/regenerate.sh", pytrace=False)
    return yaml.safe_load(path.read_text())["rosbag2_bagfile_information"]


def _rosidl_hash(type_name: str) -> str:
    """The RIHS01 hash rosidl generated for a type (share/PKG/msg/NAME.json of its package)."""
    from ament_index_python.packages import get_package_share_directory
    package, _, name = type_name.split("/")
    path = Path(get_package_share_directory(package)) / "msg" / f"{name}.json"
    hashes = json.loads(path.read_text())["type_hashes"]
    return next(h["hash_string"] for h in hashes if h["type_name"] == type_name)


def test_metadata_has_the_layout_rosbag2_jazzy_reads(metadata, ros_available):
    from grasp_harness.bag import read_messages
    assert metadata["version"] == 9
    storage = metadata["storage_identifier"]
    assert storage in EXTENSIONS
    files = metadata["relative_file_paths"]
    assert len(files) == 1 and files[0].endswith(EXTENSIONS[storage]) and (GOLDEN / files[0]).is_file()
    topics = {t["topic_metadata"]["name"]: t for t in metadata["topics_with_message_count"]}
    assert set(topics) == set(TOPICS)
    messages = read_messages(GOLDEN)
    for name, t in topics.items():
        meta = t["topic_metadata"]
        assert meta["type"] == TOPICS[name] and meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"] == _rosidl_hash(TOPICS[name])
        offered = meta["offered_qos_profiles"]
        assert isinstance(offered, list) and offered, f"{name}: no offered QoS profile"
        for profile in offered:
            assert set(profile) == QOS_KEYS
            assert profile["reliability"] in ("reliable", "best_effort")
            assert profile["durability"] in ("volatile", "transient_local")
            assert set(profile["deadline"]) == {"sec", "nsec"}
        assert t["message_count"] == sum(1 for m in messages if m.topic == name)
    stamps = [m.timestamp_ns for m in messages]
    assert metadata["message_count"] == len(messages) == sum(t["message_count"] for t in topics.values())
    assert metadata["starting_time"]["nanoseconds_since_epoch"] == min(stamps)
    assert metadata["duration"]["nanoseconds"] == max(stamps) - min(stamps)
    (entry,) = metadata["files"]
    assert entry["path"] == files[0] and entry["message_count"] == len(messages)


def test_every_input_pair_has_its_recorded_answer(metadata, ros_available):
    from grasp_harness.golden import _pairs_by_stamp, golden_params
    from grasp_harness.bag import read_messages
    messages = read_messages(GOLDEN)
    inputs = _pairs_by_stamp(messages, ("object/pose", "object/box"))
    outputs = _pairs_by_stamp(messages, ("grasp/hands", "grasp/markers"))
    params = golden_params(GOLDEN)
    assert 24 <= len(inputs) <= 60 and set(inputs) == set(outputs)
    for stamp, (hands, markers) in outputs.items():
        assert hands is not None and markers is not None, stamp
        assert len(hands.grasps) == int(params["num_samples"]) and hands.model_id == params["model_id"]


def test_the_recorded_model_is_the_shipped_default(metadata, default_model):
    from grasp_harness.golden import golden_params
    shipped = json.loads((default_model / "config.json").read_text())["model_id"]
    recorded = golden_params(GOLDEN)["model_id"]
    assert recorded == shipped, (f"the golden bag was recorded with {recorded}, models/default is "
                                 f"{shipped}: run tests/fixtures/golden_bag/regenerate.sh")


@pytest.mark.parametrize("kernel", _cpu_kernels())
def test_a_fresh_node_reproduces_the_golden_outputs(metadata, node_binary, default_model, tmp_path,
                                                   monkeypatch, kernel):
    from grasp_harness.golden import check_golden
    monkeypatch.setenv("GRASP_POSE_GEN_KERNEL", kernel)
    log = tmp_path / "node.log"
    if _fuses(kernel):
        result = check_golden(GOLDEN, default_model, log_path=log)
        assert result.mismatches == [], log.read_text()[-3000:]
        assert result.reproduced == result.pairs > 0
        return
    answers, recorded = _fresh_node_answers(default_model, log)
    assert set(answers) == set(recorded) and answers, log.read_text()[-3000:]
    for stamp, got in answers.items():
        for what, g, w in zip(("grasp/hands", "grasp/markers"), got, recorded[stamp]):
            assert _differences(g, w, what) == [], f"stamp {stamp} with the {kernel} kernel"


def test_the_bag_played_twice_back_to_back_gets_every_answer_twice(metadata, node_binary, default_model,
                                                                  tmp_path):
    """A looped bag: the second pass goes back to the first stamp; every pair is answered again,
    with the recorded answer (the latents depend on seed, stamp and sample index only)."""
    from grasp_harness.golden import check_golden
    log = tmp_path / "node.log"
    result = check_golden(GOLDEN, default_model, log_path=log, passes=2)
    assert result.mismatches == [], log.read_text()[-3000:]
    assert result.reproduced == result.pairs > 0


def _fresh_node_answers(model: Path, log: Path) -> tuple[dict, dict]:
    """What a fresh node answers to each input pair of the bag, as check_golden feeds them, and what
    the bag recorded: stamp -> (hands, markers)."""
    from rclpy.serialization import deserialize_message
    from grasp_harness.bag import read_messages
    from grasp_harness.golden import ANSWER_TIMEOUT_S, _collect_raw_outputs, _pairs_by_stamp, golden_params
    from grasp_harness.messages import BOX_TOPIC, HANDS_TOPIC, MARKERS_TOPIC, POSE_TOPIC, TOPIC_TYPES, \
        import_message_type
    from grasp_harness.replay import NodeSettings, connected_client
    params = golden_params(GOLDEN)
    k = int(params["num_samples"])
    messages = read_messages(GOLDEN)
    inputs = _pairs_by_stamp(messages, (POSE_TOPIC, BOX_TOPIC))
    settings = NodeSettings(params={"num_samples": k, "seed": int(params["seed"]), "model_path": str(model),
                                    "input_convention": params["input_convention"]}, log_path=log)
    marker_type = import_message_type(TOPIC_TYPES[MARKERS_TOPIC])
    answers = {}
    with connected_client(settings, k, params["input_convention"]) as (client, _node):
        collected = _collect_raw_outputs(client)
        for stamp in sorted(inputs):
            client.publish_pair(*inputs[stamp])
            if client.wait_for_answer(stamp, ANSWER_TIMEOUT_S) is None:
                continue
            deadline = time.monotonic() + ANSWER_TIMEOUT_S
            while stamp not in collected.markers and time.monotonic() < deadline:
                time.sleep(0.005)
            markers = deserialize_message(collected.markers[stamp][1], marker_type) if stamp in collected.markers else None
            answers[stamp] = (client.answers_for(stamp)[0].message, markers)
    return answers, _pairs_by_stamp(messages, (HANDS_TOPIC, MARKERS_TOPIC))


def _differences(got, want, path: str) -> list[str]:
    """Where two messages differ: any field but a float, or a float by more than FLOAT_TOLERANCE."""
    if hasattr(want, "get_fields_and_field_types"):
        if type(got) is not type(want):
            return [f"{path}: {type(got).__name__} instead of {type(want).__name__}"]
        return [d for f in want.get_fields_and_field_types() for d in _differences(getattr(got, f), getattr(want, f), f"{path}.{f}")]
    if isinstance(want, (str, bytes)) or not hasattr(want, "__len__"):
        if type(want).__name__.startswith("float"):
            return [] if abs(float(got) - float(want)) <= FLOAT_TOLERANCE else [f"{path}: {got} instead of {want}"]
        return [] if got == want else [f"{path}: {got!r} instead of {want!r}"]
    if len(got) != len(want):
        return [f"{path}: {len(got)} elements instead of {len(want)}"]
    return [d for i, (g, w) in enumerate(zip(got, want)) for d in _differences(g, w, f"{path}[{i}]")]


def test_bag_play_cli_feeds_a_running_node(metadata, start_node, default_model, domain_id):
    """bag.sh play --recorded-timing --wait-answers: every input pair of the golden bag is
    answered (recorded timing: the gaps of the recording, which went at the node's pace)."""
    import os
    import subprocess
    from grasp_harness.golden import golden_params
    params = golden_params(GOLDEN)
    node = start_node({"num_samples": int(params["num_samples"]), "seed": int(params["seed"])})
    proc = subprocess.run([str(REPO / "launch_scripts" / "bag.sh"), "play", str(GOLDEN),
                           "--recorded-timing", "--wait-answers", "20", "--connect-timeout", "60"],
                          env=dict(os.environ, ROS_DOMAIN_ID=str(domain_id)),
                          capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stderr + node.log_text()
    report = json.loads(proc.stdout)
    assert report["pairs"] == report["answered"] == len(_input_stamps())


def _input_stamps() -> set[int]:
    from grasp_harness.bag import header_stamp_ns, input_topic_of, read_messages
    return {header_stamp_ns(m) for m in read_messages(GOLDEN) if input_topic_of(m.topic)}
