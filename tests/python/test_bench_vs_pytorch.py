"""Tests of tools/bench_vs_pytorch.py, which sets our decoder beside the PyTorch anchor round by
round: the pairing of the two reports, the ratios it prints, and a run against the release binary
with a stand-in for the anchor (CI has no torch)."""

import json
import subprocess
import sys
from pathlib import Path

from conftest import load_tool

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "tools" / "bench_vs_pytorch.py"
BINARY = ROOT / "target" / "release" / "grasp_pose_gen"


bvp = load_tool(SCRIPT)

ANCHOR = {"threads1": {"decode_b16_p50_us": 500.0, "decode_b1024_p50_us": 12000.0, "train_samples_per_s": 4000.0},
          "threads2": {"decode_b16_p50_us": 330.0}, "torch": "2.16.0"}
OURS = {"kernel": "avx512",
        "decode": [{"threads": 1, "batch": 16, "p50_us": 200.0}, {"threads": 1, "batch": 1024, "p50_us": 8000.0},
                   {"threads": 2, "batch": 16, "p50_us": 110.0}, {"threads": 2, "batch": 64, "p50_us": 340.0}],
        "training": [{"engine": "native", "threads": 1, "batch": 64, "samples_per_s": 6000.0},
                     {"engine": "native", "threads": 2, "batch": 64, "samples_per_s": 9000.0}]}


def test_only_what_both_measured_is_paired_by_threads_and_batch():
    assert bvp.decode_pairs(ANCHOR, OURS) == {(1, 16): (500.0, 200.0), (1, 1024): (12000.0, 8000.0),
                                             (2, 16): (330.0, 110.0)}
    assert bvp.training_pairs(ANCHOR, OURS) == {("native", 1): (4000.0, 6000.0)}


def test_each_round_prints_pytorch_over_ours():
    slower = {**OURS, "decode": [dict(f, p50_us=2 * f["p50_us"]) for f in OURS["decode"]]}
    text = bvp.format_rounds([(ANCHOR, OURS), (ANCHOR, slower)])
    batch_1024 = next(line for line in text.splitlines() if line.split()[:2] == ["1", "1024"])
    assert "12,000/8,000 1.50x" in batch_1024 and "12,000/16,000 0.75x" in batch_1024
    training = next(line for line in text.splitlines() if line.split()[:2] == ["native", "1"])
    assert "4,000/6,000 1.50x" in training


def test_figures_that_moved_across_rounds_are_named():
    busier = {**ANCHOR, "threads1": {**ANCHOR["threads1"], "decode_b1024_p50_us": 20000.0}}
    nudged = {**OURS, "decode": [dict(f, p50_us=1.1 * f["p50_us"]) for f in OURS["decode"]]}
    lines = bvp.unsteady_pairs([(ANCHOR, OURS), (busier, nudged)])
    # PyTorch's batch 1,024 moved by 67 %; our 10 % everywhere is within a quiet sitting's spread
    assert lines == ["unsteady: threads 1 batch 1024: PyTorch 12,000-20,000 µs (+67%)"]
    assert bvp.unsteady_pairs([(ANCHOR, OURS), (ANCHOR, OURS)]) == []


def test_a_run_against_the_release_binary(tmp_path):
    """One round beside a stand-in anchor that prints the anchor's JSON shape: our bench runs as
    asked and both reports are kept."""
    stand_in = tmp_path / "anchor.py"
    stand_in.write_text("import json\nprint(json.dumps({'threads1': {'decode_b1_p50_us': 100.0, "
                        "'decode_b16_p50_us': 400.0}, 'threads2': {}, 'torch': 'stand-in'}))\n")
    out = tmp_path / "rounds.json"
    done = subprocess.run([sys.executable, str(SCRIPT), "--anchor", str(stand_in), "--binary", str(BINARY),
                           "--rounds", "1", "--batches", "1", "16", "--threads", "1", "--json", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = {tuple(line.split()[:2]) for line in done.stdout.splitlines()}
    assert {("1", "1"), ("1", "16")} <= rows, done.stdout
    (report,) = json.loads(out.read_text())
    assert {(f["threads"], f["batch"]) for f in report["ours"]["decode"]} == {(1, 1), (1, 16)}
    assert report["pytorch"]["torch"] == "stand-in"
