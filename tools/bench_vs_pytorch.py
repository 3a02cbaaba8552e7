#!/usr/bin/env python3
"""Our decoder beside the dissertation's PyTorch stack, in one sitting: the PyTorch anchor
(`pytorch_cvae_bench.py`, from the project's shared anchors) and `grasp_pose_gen bench --json`
run alternately, `--rounds` times, after one untimed anchor run (PyTorch's first run on a machine is
slower), and the p50s and ratios are printed per round. Speed on shared machines moves with the
host's load, so only figures of the same round compare, and figures that moved by more than 15 %
across the rounds are named.

    tools/bench_vs_pytorch.py --python /path/to/venv-with-torch/bin/python [--rounds 3] [--training]

Needs only the standard library here; the anchor needs torch in the Python given.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DEFAULT_ANCHOR = REPO.parent / "shared" / "anchors" / "pytorch_cvae_bench.py"
DEFAULT_BINARY = REPO / "target" / "release" / "grasp_pose_gen"


def run_json(command: list[str]) -> dict:
    """The JSON a command prints on stdout; its stderr is shown when it fails."""
    done = subprocess.run(command, capture_output=True, text=True, cwd=REPO)
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(command)} failed ({done.returncode}):\n{done.stderr[-2000:]}")
    return json.loads(done.stdout)


def decode_pairs(anchor: dict, ours: dict) -> dict[tuple[int, int], tuple[float, float]]:
    """(threads, batch) -> (PyTorch p50 µs, our p50 µs), for every pair both measured."""
    pairs = {}
    for figure in ours["decode"]:
        key = f"decode_b{figure['batch']}_p50_us"
        theirs = anchor.get(f"threads{figure['threads']}", {}).get(key)
        if theirs is not None:
            pairs[(figure["threads"], figure["batch"])] = (theirs, figure["p50_us"])
    return pairs


def training_pairs(anchor: dict, ours: dict) -> dict[tuple[str, int], tuple[float, float]]:
    """(our engine, threads) -> (PyTorch samples/s, ours), at the anchor's batch of 64."""
    pairs = {}
    for figure in ours.get("training", []):
        theirs = anchor.get(f"threads{figure['threads']}", {}).get("train_samples_per_s")
        if theirs is not None and figure.get("samples_per_s") and figure["batch"] == 64:
            pairs[(str(figure["engine"]), figure["threads"])] = (theirs, figure["samples_per_s"])
    return pairs


def format_rounds(rounds: list[tuple[dict, dict]]) -> str:
    """One line per measured pair: each round's PyTorch / ours and the ratio (PyTorch's time over
    ours for decodes, our rate over PyTorch's for training: above 1 is ours ahead)."""
    decodes = [decode_pairs(a, o) for a, o in rounds]
    trainings = [training_pairs(a, o) for a, o in rounds]
    lines = [f"{'threads':>7} {'batch':>6}  PyTorch / ours p50 (µs), ratio, by round"]
    for key in sorted(decodes[0]):
        cells = [f"{d[key][0]:,.0f}/{d[key][1]:,.0f} {d[key][0] / d[key][1]:.2f}x" for d in decodes if key in d]
        lines.append(f"{key[0]:>7} {key[1]:>6}  " + " | ".join(cells))
    if trainings[0]:
        lines.append(f"{'engine':>7} {'thr':>6}  training, batch 64: PyTorch / ours samples/s, ratio, by round")
        for key in sorted(trainings[0]):
            cells = [f"{t[key][0]:,.0f}/{t[key][1]:,.0f} {t[key][1] / t[key][0]:.2f}x" for t in trainings if key in t]
            lines.append(f"{key[0]:>7} {key[1]:>6}  " + " | ".join(cells))
    return "\n".join(lines)


# How far one figure may move across the rounds of a sitting before the host is taken to have
# moved under it: three quiet sittings of the same build agreed within about 15 %.
STEADY_SPREAD = 0.15


def unsteady_pairs(rounds: list[tuple[dict, dict]]) -> list[str]:
    """A line for each decode whose PyTorch or our p50 spread by more than STEADY_SPREAD across the
    rounds (largest over smallest): their ratios say more about the host's load than either side."""
    decodes = [decode_pairs(a, o) for a, o in rounds]
    lines = []
    for key in sorted(decodes[0]):
        sides = []
        for name, side in (("PyTorch", 0), ("ours", 1)):
            values = [d[key][side] for d in decodes if key in d]
            if max(values) > (1 + STEADY_SPREAD) * min(values):
                sides.append(f"{name} {min(values):,.0f}-{max(values):,.0f} µs (+{max(values) / min(values) - 1:.0%})")
        if sides:
            lines.append(f"unsteady: threads {key[0]} batch {key[1]}: " + ", ".join(sides))
    return lines


def cpu_name() -> str:
    """The CPU's model name with its family and model numbers (VMs often name just "Xeon")."""
    fields = {}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            key, _, value = line.partition(":")
            fields.setdefault(key.strip(), value.strip())
    except OSError:
        return platform.processor() or "unknown CPU"
    return f"{fields.get('model name', 'unknown CPU')} (family {fields.get('cpu family', '?')} model {fields.get('model', '?')})"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--python", default=sys.executable, help="a Python with torch, for the anchor")
    parser.add_argument("--anchor", type=Path, default=DEFAULT_ANCHOR, help="pytorch_cvae_bench.py")
    parser.add_argument("--binary", type=Path, default=DEFAULT_BINARY, help="grasp_pose_gen (release build)")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--batches", type=int, nargs="+", help="our batch sizes (default: bench's, the anchor's four)")
    parser.add_argument("--threads", type=int, nargs="+", help="our thread counts (default: bench's, 1 and 2)")
    parser.add_argument("--training", action="store_true", help="compare training too (slower)")
    parser.add_argument("--json", type=Path, help="write every round's two JSON reports here")
    args = parser.parse_args(argv)
    for path, what in ((args.anchor, "anchor script"), (args.binary, "grasp_pose_gen binary")):
        if not path.exists():
            parser.error(f"{what} {path} does not exist")
    if args.rounds < 1:
        parser.error("--rounds must be at least 1")
    anchor = [args.python, str(args.anchor)]
    ours = [str(args.binary), "bench", "--json"] + ([] if args.training else ["--no-training"])
    ours += [a for b in args.batches or [] for a in ("--batches", str(b))]
    ours += [a for t in args.threads or [] for a in ("--threads", str(t))]
    run_json(anchor)  # untimed: the first PyTorch run of a sitting is slower
    rounds = []
    for i in range(args.rounds):
        rounds.append((run_json(anchor), run_json(ours)))
        print(f"round {i + 1} of {args.rounds} done", file=sys.stderr)
    first = rounds[0][1]
    print(f"{cpu_name()}, our kernel {first['kernel']}, PyTorch {rounds[0][0].get('torch', '?')}")
    print(format_rounds(rounds))
    unsteady = unsteady_pairs(rounds)
    if unsteady:
        print("\n".join(unsteady))
        print(f"(spread across rounds over {STEADY_SPREAD:.0%}: the host's load moved; "
              "compare those only within a round, or run again when the host is quiet)")
    if args.json:
        args.json.write_text(json.dumps([{"pytorch": a, "ours": o} for a, o in rounds], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
