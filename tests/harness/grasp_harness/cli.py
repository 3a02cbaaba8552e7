"""The harness's commands: replay, echo, bag, golden and rclpy-compare, each a console script
(grasp-replay, grasp-echo, ...; launch_scripts/replay.sh, echo.sh and bag.sh call the first three)
and a subcommand of `python -m grasp_harness`."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from .env import DEFAULT_MODEL, HO3D_MINI, OUT_DIR, parse_node_cmd, ros_context
from .ho3d import HO3DError, read_frames, resolve_list
from .splits import SplitError, test_sequences_of_model


def _param_pair(text: str) -> tuple[str, str]:
    name, sep, value = text.partition(":=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected NAME:=VALUE, got {text!r}")
    return name, value


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def _add_node_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("the node")
    how = g.add_mutually_exclusive_group()
    how.add_argument("--node-cmd", help="command that starts the node, instead of "
                     "`target/release/grasp_pose_gen node --ros-args --params-file "
                     "params/grasp_pose_gen.yaml`; -p num_samples/input_convention/... are appended")
    how.add_argument("--use-running-node", action="store_true",
                     help="talk to a node already running on ROS_DOMAIN_ID (or --domain-id)")
    g.add_argument("--domain-id", type=int, help="with --use-running-node: its ROS_DOMAIN_ID")
    g.add_argument("--model", help="model directory for the node (-p model_path:=...)")
    g.add_argument("--seed", type=int, help="the node's seed parameter")
    g.add_argument("--param", action="append", type=_param_pair, default=[], metavar="NAME:=VALUE",
                   help="another node parameter (repeatable)")
    g.add_argument("--namespace", default="",
                   help="the node's namespace, e.g. /robot (a started node gets -r __ns:=...)")
    g.add_argument("--qos-reliability", choices=("reliable", "best_effort"), default="reliable",
                   help="QoS of the harness's publishers and subscriber")
    g.add_argument("--node-log", default=str(OUT_DIR / "node.log"),
                   help="where the started node's output goes")
    g.add_argument("--connect-timeout", type=_positive_float, default=60.0,
                   help="seconds to wait for the node to appear on the graph")


def _add_replay_arguments(r: argparse.ArgumentParser) -> None:
    r.add_argument("--ho3d", required=True, help="HO-3D_v3 directory (train.txt, train/SEQ/meta/)")
    r.add_argument("--json", help="write the report as JSON here")
    r.add_argument("--list", help="frame list: a file in the HO-3D directory or a path "
                   "(default train.txt)")
    r.add_argument("--sequences", help="comma-separated sequences to replay (default: all listed)")
    r.add_argument("--split-from-model", metavar="MODEL_DIR",
                   help="replay the sequences this model held out for testing (config.json "
                   "provenance.split); the node runs this model unless --model says otherwise")
    r.add_argument("--max-frames-per-sequence", type=_positive_int,
                   help="take at most this many frames of each sequence (in list order)")
    pace = r.add_mutually_exclusive_group()
    pace.add_argument("--rate", type=_positive_float, help="pairs per second")
    pace.add_argument("--as-fast-as-answered", action="store_true",
                      help="send each pair when the previous one was answered (the default)")
    r.add_argument("--convention", choices=("opengl", "optical"), default="opengl",
                   help="frame convention of what is published (the node is told the same)")
    r.add_argument("--stamp", choices=("video", "clock"), default="video",
                   help="stamps from the frame number at 30 fps, or the wall clock")
    r.add_argument("--frame-id", help="header frame_id (default ho3d_camera[_optical])")
    r.add_argument("--k", type=_positive_int, default=16, help="grasps per pair (num_samples)")
    r.add_argument("--timeout", type=_positive_float, default=10.0,
                   help="seconds to wait for an answer")
    r.add_argument("--pictures", metavar="OUTDIR", help="write PNGs of a few frames here")
    r.add_argument("--latency-sweep", action="store_true",
                   help="instead of scoring: p50/p99 latency at K=1 and 16 and the highest rate "
                   "with no answer missing")
    _add_node_arguments(r)


def _add_echo_arguments(e: argparse.ArgumentParser) -> None:
    e.add_argument("topic")
    e.add_argument("--count", type=_positive_int, help="stop after this many messages")
    e.add_argument("--type", default="auto", help="pkg/msg/Name, or auto to read it off the graph")
    e.add_argument("--timeout", type=_positive_float, default=10.0,
                   help="seconds to wait for the topic, and (with --count) between messages")
    e.add_argument("--domain-id", type=int, help="ROS_DOMAIN_ID (default: the environment's)")


def _add_bag_arguments(b: argparse.ArgumentParser) -> None:
    bsub = b.add_subparsers(dest="bag_command", required=True)
    rec = bsub.add_parser("record", help="record object/pose, object/box, grasp/hands, grasp/markers")
    rec.add_argument("out", help="bag directory to create (must not exist)")
    rec.add_argument("--storage", choices=("sqlite3", "mcap"), default="sqlite3")
    rec.add_argument("--duration", type=_positive_float, help="seconds (default: until Ctrl-C)")
    rec.add_argument("--namespace", default="")
    rec.add_argument("--qos-reliability", choices=("reliable", "best_effort"), default="reliable")
    rec.add_argument("--domain-id", type=int)
    play = bsub.add_parser("play", help="publish a bag's object/pose and object/box into the node")
    play.add_argument("bag")
    timing = play.add_mutually_exclusive_group()
    timing.add_argument("--as-fast-as-possible", action="store_true", help="(the default)")
    timing.add_argument("--recorded-timing", action="store_true",
                        help="keep the gaps between messages as recorded")
    play.add_argument("--wait-answers", type=_positive_float, metavar="S",
                      help="then wait up to S seconds for grasp/hands answers and count them")
    play.add_argument("--namespace", default="")
    play.add_argument("--connect-timeout", type=_positive_float, default=30.0)
    play.add_argument("--domain-id", type=int)


def _add_golden_arguments(g: argparse.ArgumentParser) -> None:
    gsub = g.add_subparsers(dest="golden_command", required=True)
    grec = gsub.add_parser("record", help="write a new golden bag")
    grec.add_argument("out", help="bag directory to create (must not exist)")
    grec.add_argument("--ho3d", default=str(HO3D_MINI))
    grec.add_argument("--per-sequence", type=_positive_int, default=3)
    grec.add_argument("--k", type=_positive_int, default=4)
    grec.add_argument("--seed", type=int, default=7)
    grec.add_argument("--storage", choices=("sqlite3", "mcap"), default="mcap")
    gchk = gsub.add_parser("check", help="replay a golden bag through a fresh node and compare")
    gchk.add_argument("bag")
    for p in (grec, gchk):
        p.add_argument("--model", default=str(DEFAULT_MODEL))
        p.add_argument("--node-cmd", help="command that starts the node (default: the release binary)")


def _add_rclpy_compare_arguments(c: argparse.ArgumentParser) -> None:
    c.add_argument("--ho3d", default=str(HO3D_MINI),
                   help="HO-3D_v3 directory whose frames are sent (default: the committed fixture)")
    c.add_argument("--k", type=_positive_int, default=16, help="grasps per pair (num_samples)")
    c.add_argument("--pairs", type=_positive_int, default=200,
                   help="pairs per node and round, one in flight at a time")
    c.add_argument("--rounds", type=_positive_int, default=3,
                   help="rounds; each measures our node, then the anchor (interleaved)")
    c.add_argument("--anchor-threads", type=int, default=0,
                   help="torch threads of the anchor node (0: torch's default)")
    c.add_argument("--service-calls", type=int, default=200,
                   help="timed generate_grasps calls of our node, one detection each (0: none)")
    c.add_argument("--service-k", type=_positive_int, default=1, help="grasps per detection of a service call")
    c.add_argument("--service-objects", type=_positive_int, default=1, help="detections per service call")
    c.add_argument("--only-service", action="store_true",
                   help="time the service alone: no anchor (no torch needed), no topic latencies")
    c.add_argument("--deserialise-repeats", type=_positive_int, default=2000,
                   help="timed rclpy deserialisations of one answer")
    c.add_argument("--timeout", type=_positive_float, default=10.0,
                   help="seconds to wait for an answer")
    c.add_argument("--node-cmd", help="command that starts our node (default: the release binary)")
    c.add_argument("--json", help="write the figures as JSON here")


# name: (one-line help, the function that adds its arguments); _run dispatches on the name
COMMANDS = {
    "replay": ("replay HO-3D frames through the node and score its answers", _add_replay_arguments),
    "echo": ("print a topic's messages as YAML (like ros2 topic echo)", _add_echo_arguments),
    "bag": ("record or play rosbag2 bags of the node's topics", _add_bag_arguments),
    "golden": ("record or check the golden bag (fixture inputs + the default model's answers)",
               _add_golden_arguments),
    "rclpy-compare": ("answer latency from rclpy: our node against an rclpy + PyTorch node, and "
                      "what rclpy spends taking one answer", _add_rclpy_compare_arguments),
}
EPILOG = ("exit status: 0 done (replay: every pair answered), 1 bad input or setup, "
          "3 answers missing or outputs differ")


def _build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m grasp_harness", description=__doc__,
                                     epilog=EPILOG)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (help_text, add_arguments) in COMMANDS.items():
        add_arguments(sub.add_parser(name, help=help_text, description=help_text, epilog=EPILOG))
    return parser


def _node_settings(args):
    from .replay import NodeSettings
    params = dict(args.param)
    # the sequences a model held out only mean something for that model
    model = args.model or getattr(args, "split_from_model", None)
    if model:
        params["model_path"] = str(Path(model).resolve())  # the node runs in the repository
    if args.seed is not None:
        params["seed"] = args.seed
    domain = args.domain_id
    if args.use_running_node and domain is None and os.environ.get("ROS_DOMAIN_ID"):
        domain = int(os.environ["ROS_DOMAIN_ID"])
    return NodeSettings(command_base=parse_node_cmd(args.node_cmd), params=params,
                        use_running=args.use_running_node, domain_id=domain,
                        namespace=args.namespace, log_path=Path(args.node_log),
                        connect_timeout_s=args.connect_timeout,
                        qos_reliability=args.qos_reliability)


def _selected_sequences(args) -> list[str] | None:
    chosen = [s for s in args.sequences.split(",") if s] if args.sequences else None
    if args.split_from_model:
        held_out = test_sequences_of_model(Path(args.split_from_model))
        chosen = held_out if chosen is None else [s for s in chosen if s in held_out]
    return chosen


def run_replay(args) -> int:
    from . import replay as rp
    from .report import build_report, format_table, write_json
    root = Path(args.ho3d)
    selection = read_frames(root, resolve_list(root, args.list), _selected_sequences(args),
                            max_frames_per_sequence=args.max_frames_per_sequence)
    if not selection.frames:
        print(f"error: no annotated frames selected in {root}", file=sys.stderr)
        return 1
    print(f"{len(selection.frames)} frames of {len(selection.sequences())} sequences "
          f"({len(selection.skipped_unannotated)} unannotated skipped)", file=sys.stderr)
    settings = rp.ReplaySettings(k=args.k, convention=args.convention, stamp=args.stamp,
                                 rate_hz=args.rate, timeout_s=args.timeout, frame_id=args.frame_id)
    node_settings = _node_settings(args)
    if args.latency_sweep:
        figures = rp.latency_sweep(selection.frames, settings, node_settings)
        print(rp.format_sweep(figures))
        if args.json:
            write_json({"latency_sweep": figures, "convention": args.convention}, Path(args.json))
        return 0
    results, extra = rp.replay(selection.frames, settings, node_settings)
    report = build_report(results, {**settings.as_dict(), **extra,
                                    "frames_skipped_unannotated": len(selection.skipped_unannotated),
                                    "ho3d": str(root)})
    print(format_table(report))
    if args.json:
        write_json(report, Path(args.json))
    if args.pictures:
        from .plot import draw_some
        for path in draw_some(results, Path(args.pictures)):
            print(f"picture: {path}", file=sys.stderr)
    return 0 if report["answered"] == report["sent"] else 3


def run_echo(args) -> int:
    from .echo import echo
    with ros_context(args.domain_id) as context:
        try:
            echo(context, args.topic, args.type, args.count, args.timeout)
        except KeyboardInterrupt:
            pass
    return 0


def run_bag(args) -> int:
    from . import bag
    with ros_context(args.domain_id) as context:
        if args.bag_command == "record":
            counts = bag.record(context, Path(args.out), args.storage, args.duration,
                                args.namespace, reliability=args.qos_reliability)
            for topic, n in counts.items():
                print(f"{topic}: {n} messages", file=sys.stderr)
            return 0
        timing = "recorded" if args.recorded_timing else "as_fast_as_possible"
        report = bag.play(context, Path(args.bag), timing, args.namespace, args.connect_timeout,
                          args.wait_answers)
        print(json.dumps(report))
        if args.wait_answers and report["answered"] < report["pairs"]:
            return 3
        return 0


def run_golden(args) -> int:
    from . import golden
    if args.golden_command == "record":
        frames = golden.pick_frames(read_frames(Path(args.ho3d)).frames, args.per_sequence)
        summary = golden.record_golden(Path(args.out), frames, args.k, args.seed, Path(args.model),
                                       args.storage, parse_node_cmd(args.node_cmd))
        print(json.dumps(summary))
        return 0
    result = golden.check_golden(Path(args.bag), Path(args.model), parse_node_cmd(args.node_cmd))
    print(f"{result.reproduced} of {result.pairs} pairs reproduced exactly")
    for line in result.mismatches:
        print(f"mismatch: {line}")
    return 0 if result.reproduced == result.pairs else 3


def run_rclpy_compare(args) -> int:
    from . import rclpy_compare as rc
    from .report import write_json
    frames = read_frames(Path(args.ho3d)).frames
    if not frames:
        print(f"error: no annotated frames in {args.ho3d}", file=sys.stderr)
        return 1
    if args.only_service:
        if args.service_calls <= 0:
            print("error: --only-service needs --service-calls above 0", file=sys.stderr)
            return 1
        figures = {"service": rc.service_round_trip(frames, args.service_calls, args.service_k, args.timeout,
                                                    parse_node_cmd(args.node_cmd), args.service_objects)}
        print(rc.format_service(figures["service"]))
        if args.json:
            write_json(figures, Path(args.json))
        return 0 if figures["service"]["failed"] == 0 else 3
    settings = rc.CompareSettings(k=args.k, pairs=args.pairs, rounds=args.rounds,
                                  anchor_threads=args.anchor_threads, timeout_s=args.timeout,
                                  our_command=parse_node_cmd(args.node_cmd))
    figures = {"latency": rc.compare_latency(frames, settings),
               "deserialise": rc.deserialise_cost((1, args.k), args.deserialise_repeats)}
    if args.service_calls > 0:
        figures["service"] = rc.service_round_trip(frames, args.service_calls, args.service_k, args.timeout,
                                                   parse_node_cmd(args.node_cmd), args.service_objects)
    print(rc.format_comparison(figures))
    if args.json:
        write_json(figures, Path(args.json))
    return 0


def _run(args) -> int:
    runs = {"replay": run_replay, "echo": run_echo, "bag": run_bag, "golden": run_golden,
            "rclpy-compare": run_rclpy_compare}
    try:
        return runs[args.command](args)
    except (HO3DError, SplitError, ValueError, FileNotFoundError, TimeoutError, RuntimeError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


def main(argv: list[str] | None = None) -> int:
    """python -m grasp_harness COMMAND ..."""
    return _run(_build_parser().parse_args(argv))


def _console(command: str) -> int:
    """The console script grasp-COMMAND: the command's own parser, the same run."""
    help_text, add_arguments = COMMANDS[command]
    parser = argparse.ArgumentParser(prog=f"grasp-{command}", description=help_text, epilog=EPILOG)
    add_arguments(parser)
    args = parser.parse_args()
    args.command = command
    return _run(args)


def replay() -> int:
    return _console("replay")


def echo() -> int:
    return _console("echo")


def bag() -> int:
    return _console("bag")


def golden() -> int:
    return _console("golden")


def rclpy_compare() -> int:
    return _console("rclpy-compare")
