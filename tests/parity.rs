//! Parity with PyTorch on the dissertation author's real checkpoints: the serving kernel, the
//! `decode` subcommand on the `.pth` itself and on the imported model directory all reproduce what
//! PyTorch computed (`*.reference.safetensors`) to 1e-4.

mod shared_fixtures;

use std::path::{Path, PathBuf};
use std::process::Command;

use grasp_pose_gen::model::kernels::Scratch;
use grasp_pose_gen::model::weights::{load_safetensors, HostTensor, NamedTensors};
use grasp_pose_gen::model::{decoder_kernel, encoder_kernel};
use grasp_pose_gen::model_dir::import::read_checkpoint;

const TOLERANCE: f32 = 1e-4;

/// (checkpoint, architecture, latent) as the brief describes them.
const CHECKPOINTS: [(&str, &str, usize); 2] =
    [("cvae_02_weights_2", "cvae_02", 64), ("cvae_01_weights", "cvae_01", 32)];

fn reference(fixtures: &Path, name: &str) -> NamedTensors {
    load_safetensors(&fixtures.join(format!("{name}.reference.safetensors")))
        .expect("reference tensors load")
}

fn tensor<'a>(t: &'a NamedTensors, name: &str) -> &'a HostTensor {
    t.get(name).unwrap_or_else(|| panic!("reference tensor {name} missing"))
}

/// Row-wise concatenation of two matrices.
fn hstack(a: &HostTensor, b: &HostTensor) -> Vec<f32> {
    let (ca, cb) = (a.shape[1], b.shape[1]);
    a.data
        .chunks_exact(ca)
        .zip(b.data.chunks_exact(cb))
        .flat_map(|(x, y)| x.iter().chain(y).copied())
        .collect()
}

fn assert_close(got: &[f32], want: &HostTensor, what: &str) {
    assert_eq!(got.len(), want.data.len(), "{what}: length");
    let worst = got.iter().zip(&want.data).map(|(g, w)| (g - w).abs()).fold(0.0f32, f32::max);
    assert!(worst <= TOLERANCE, "{what}: largest difference {worst} exceeds {TOLERANCE}");
}

#[test]
fn the_kernel_reproduces_pytorch_on_both_checkpoints() {
    let Some(fixtures) = shared_fixtures::dissertation_checkpoints(
        "the_kernel_reproduces_pytorch_on_both_checkpoints",
    ) else {
        return;
    };
    for (name, arch_name, latent) in CHECKPOINTS {
        let checkpoint = read_checkpoint(&fixtures.join(format!("{name}.pth")), None).unwrap();
        assert_eq!(
            (checkpoint.arch.name.as_str(), checkpoint.arch.latent_dim),
            (arch_name, latent),
            "{name}: inferred arch"
        );
        let r = reference(&fixtures, name);
        let (z, c, x) = (tensor(&r, "z"), tensor(&r, "c"), tensor(&r, "x"));
        let rows = z.shape[0];
        let mut scratch = Scratch::default();

        let decoder = decoder_kernel(&checkpoint.arch, &checkpoint.weights).unwrap();
        let mut decoded = Vec::new();
        decoder.forward(&hstack(z, c), rows, &mut scratch, &mut decoded);
        assert_close(&decoded, tensor(&r, "decoded"), &format!("{name}: decoded"));
        decoder.forward(&hstack(z, c), rows, &mut Scratch::with_threads(2), &mut decoded);
        assert_close(&decoded, tensor(&r, "decoded"), &format!("{name}: decoded on 2 threads"));

        let encoder = encoder_kernel(&checkpoint.arch, &checkpoint.weights).unwrap();
        let mut encoded = Vec::new();
        encoder.forward(&hstack(x, c), rows, &mut scratch, &mut encoded);
        let (mean, log_var): (Vec<f32>, Vec<f32>) = {
            let halves = encoded.chunks_exact(2 * latent).map(|row| row.split_at(latent));
            let (m, v): (Vec<&[f32]>, Vec<&[f32]>) = halves.unzip();
            (m.concat(), v.concat())
        };
        assert_close(&mean, tensor(&r, "enc_mean"), &format!("{name}: encoder mean"));
        assert_close(&log_var, tensor(&r, "enc_log_var"), &format!("{name}: encoder log-variance"));
    }
}

fn scratch_dir(tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("gpg-parity-{}-{tag}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn run_ok(args: &[&std::ffi::OsStr]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_grasp_pose_gen")).args(args).output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "grasp_pose_gen {args:?} failed: {stderr}");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn decode_with(fixtures: &Path, model: &Path, name: &str, output: &Path) -> HostTensor {
    let input = fixtures.join(format!("{name}.reference.safetensors"));
    run_ok(&[
        "decode".as_ref(),
        "--model".as_ref(),
        model.as_os_str(),
        "--input".as_ref(),
        input.as_os_str(),
        "--output".as_ref(),
        output.as_os_str(),
    ]);
    load_safetensors(output).unwrap().remove("decoded").expect("decode writes `decoded`")
}

#[test]
fn the_decode_command_reproduces_pytorch_from_the_pth_and_from_an_import() {
    let Some(fixtures) = shared_fixtures::dissertation_checkpoints(
        "the_decode_command_reproduces_pytorch_from_the_pth_and_from_an_import",
    ) else {
        return;
    };
    for (name, arch_name, _) in CHECKPOINTS {
        let dir = scratch_dir(name);
        let pth = fixtures.join(format!("{name}.pth"));
        let want = tensor(&reference(&fixtures, name), "decoded").clone();

        let from_pth = decode_with(&fixtures, &pth, name, &dir.join("from_pth.safetensors"));
        assert_eq!(from_pth.shape, want.shape);
        assert_close(&from_pth.data, &want, &format!("{name}: decode --model .pth"));

        let model_dir = dir.join("model");
        let printed = run_ok(&[
            "import-pth".as_ref(),
            "--pth".as_ref(),
            pth.as_os_str(),
            "--out".as_ref(),
            model_dir.as_os_str(),
        ]);
        assert!(printed.contains(arch_name), "import-pth printed {printed:?}");
        let from_dir = decode_with(&fixtures, &model_dir, name, &dir.join("from_dir.safetensors"));
        assert_close(&from_dir.data, &want, &format!("{name}: decode --model DIR"));
        std::fs::remove_dir_all(&dir).ok();
    }
}
