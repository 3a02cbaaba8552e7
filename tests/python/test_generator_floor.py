"""Tests of tools/synth/generator_floor.py, the best-of-K floor a perfect sampler gets on a synthetic set.

The floor is only meaningful if it scores exactly the held-out frames the set holds, and if its
best-of-K selection and object-frame mapping are right: the tests check both against the committed
fixture and against a pool that contains the held-out sequences themselves.
"""

import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np

from conftest import load_tool

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "tools" / "synth" / "generator_floor.py"
FIXTURE = ROOT / "tests" / "fixtures" / "ho3d_mini"
# tests/fixtures/ho3d_mini/README.md: --sequences 10 --frames 30 --seed 7 --unannotated 3
FIXTURE_SET = dict(n_sequences=10, n_frames=30, n_unannotated=3, seed=7)


gf = load_tool(SCRIPT)


def _fixture_object_frame_hands(sequence):
    """Object-frame joints of the fixture's annotated frames, computed here from the pickles."""
    hands = []
    for path in sorted((FIXTURE / "train" / sequence / "meta").glob("*.pkl")):
        with open(path, "rb") as fh:
            frame = pickle.load(fh)
        if frame["handJoints3D"] is None:
            continue
        rotation = gf.synth.axis_angle_to_matrix(np.asarray(frame["objRot"], np.float64).reshape(3))
        offset = np.asarray(frame["handJoints3D"], np.float64) - np.asarray(frame["objTrans"], np.float64).reshape(3)
        hands.append(offset @ rotation)
    return np.stack(hands)


def _spec(name):
    return {s.name: s for s in gf.synth.sequence_specs(FIXTURE_SET["n_sequences"])}[name]


def test_regenerated_held_out_frames_are_the_sets_frames():
    for name in ("MC1", "SM2", "ABF10"):
        regenerated = gf.sequence_hands(_spec(name), FIXTURE_SET["seed"], FIXTURE_SET["n_frames"],
                                        FIXTURE_SET["n_unannotated"])
        stored = _fixture_object_frame_hands(name)
        assert regenerated.shape == stored.shape == (27, 21, 3)
        np.testing.assert_allclose(regenerated, stored, atol=1e-5)


def test_floor_falls_with_k_and_vanishes_when_the_pool_holds_the_held_out_sequence():
    args = dict(FIXTURE_SET, ks=[1, 4, 8], pool_sequences=8, draws=20)
    fresh = gf.floor(["MC1", "SM2"], pool_seed=1000, **args)
    assert fresh["frames"] == 54
    assert set(fresh["per_object"]) == {_spec("MC1").obj.name, _spec("SM2").obj.name}
    assert fresh["k"][1] > fresh["k"][4] > fresh["k"][8] > 0
    # With the set's own seed, each object's pool starts with its held-out sequence (index < 10), so
    # best of the whole pool is at most that sequence's jitter about its first frame: a few mm, far
    # below the fresh pool's figure.
    own = gf.floor(["MC1", "SM2"], pool_seed=FIXTURE_SET["seed"], **dict(args, ks=[8]))
    assert own["k"][8] < 8.0 < fresh["k"][8]


def _run(*args):
    return subprocess.run([sys.executable, str(SCRIPT), *args], capture_output=True, text=True)


def test_cli_prints_a_table_and_json():
    common = ["--sequences", "10", "--frames", "30", "--seed", "7", "--test", "MC1", "-k", "2,4", "--pool", "4"]
    table = _run(*common)
    assert table.returncode == 0, table.stderr
    assert "SYNTHETIC" in table.stdout and "003_cracker_box" in table.stdout
    as_json = _run(*common, "--json")
    assert as_json.returncode == 0, as_json.stderr
    import json
    result = json.loads(as_json.stdout)
    assert result["frames"] == 27 and set(result["k"]) == {"2", "4"}


def test_cli_refuses_what_it_cannot_honour():
    same_seed = _run("--seed", "7", "--pool-seed", "7", "--test", "MC1")
    assert same_seed.returncode == 2 and "--pool-seed must differ" in same_seed.stderr
    unknown = _run("--sequences", "10", "--seed", "7", "--test", "MC1,XX99")
    assert unknown.returncode == 2 and "XX99" in unknown.stderr
    too_many = _run("--sequences", "10", "--frames", "30", "--seed", "7", "--test", "MC1", "-k", "9", "--pool", "8")
    assert too_many.returncode == 2 and "raise --pool" in too_many.stderr
