"""Replay accuracy through the node agrees with `grasp_pose_gen eval` on the same frames.

Both draw each frame's latents from (seed, video stamp, sample index) (sampler::GraspModel::latents,
from the model's latent bank, and sampler::video_stamp), so the node answers a replayed frame with the very samples eval scores; the
MPJPE figures must then agree within 1 mm (the requirement), and in fact to float rounding: the
per-object figures are held to 0.001 mm, which also catches replayed stamps that differ from eval's
(other latents shift a per-object mean by a few hundredths of a millimetre even for a model whose
output hardly depends on z, far more for a trained one).
"""

from __future__ import annotations

import json
import subprocess

import pytest

from conftest import HO3D_MINI, REPO

K = 16
SEED = 3


@pytest.fixture(scope="module")
def prepared(tmp_path_factory, node_binary):
    out = tmp_path_factory.mktemp("prepared") / "ho3d_mini.safetensors"
    proc = subprocess.run([str(node_binary), "prepare", "--ho3d", str(HO3D_MINI), "--out", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    return out


def _eval(node_binary, model, prepared) -> dict:
    cmd = [str(node_binary), "eval", "--model", str(model), "--data", str(prepared),
           "--split", "all", "--samples", str(K), "--seed", str(SEED), "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=REPO)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stderr}"
    return json.loads(proc.stdout)


def test_replay_through_the_node_agrees_with_eval(node_binary, default_model, prepared, tmp_path,
                                                  ho3d_mini_frames):
    from grasp_harness.replay import NodeSettings, ReplaySettings, replay
    from grasp_harness.report import build_report
    evaluated = _eval(node_binary, default_model, prepared)
    settings = ReplaySettings(k=K, timeout_s=10.0)
    node = NodeSettings(params={"seed": SEED, "model_path": str(default_model)},
                        log_path=tmp_path / "node.log")
    results, extra = replay(ho3d_mini_frames, settings, node)
    report = build_report(results, extra)
    assert report["sent"] == report["answered"] == len(ho3d_mini_frames) == evaluated["frames"]
    assert evaluated["k"] == K
    assert report["mpjpe_mm_k1"] == pytest.approx(evaluated["mpjpe_mm_k1"], abs=1.0)
    assert report["mpjpe_mm_best_of_k"] == pytest.approx(evaluated["mpjpe_mm_best_of_k"], abs=1.0)
    assert set(report["per_object"]) == set(evaluated["per_object"])
    for obj, figures in evaluated["per_object"].items():
        ours = report["per_object"][obj]
        assert ours["answered"] == figures["frames"], obj
        assert ours["mpjpe_mm_k1"] == pytest.approx(figures["mpjpe_mm_k1"], abs=1e-3), obj
        assert ours["mpjpe_mm_best_of_k"] == pytest.approx(figures["mpjpe_mm_best_of_k"], abs=1e-3), obj
    # best of K can only be better than one sample: a sanity check that the K samples differ
    assert report["mpjpe_mm_best_of_k"] < report["mpjpe_mm_k1"]
