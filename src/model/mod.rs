//! The grasp model as pure math: architectures, weights, the candle CVAE and the native trainer
//! (training), the serving kernels, the latent bank. No ROS, no feature frames, no model directories.

pub mod arch;
pub mod cvae;
pub mod kernels;
pub mod latent_bank;
pub mod native;
pub mod pool;
pub mod pth;
pub mod weights;

use arch::ArchSpec;
use kernels::{Isa, KernelError, PackedMlp, Scratch};
use weights::{HostTensor, NamedTensors};

/// Builds the serving kernel of an MLP from its PyTorch-named tensors, folding each eval-mode
/// BatchNorm (cvae_03) into the Linear before it; Dropout is the identity at inference.
fn mlp_kernel(
    arch: &ArchSpec,
    net: &str,
    linears: usize,
    w: &NamedTensors,
) -> Result<PackedMlp, KernelError> {
    let layers: Vec<(HostTensor, HostTensor)> = (0..linears)
        .map(|k| {
            let i = arch.linear_index(k);
            let weight = w[&format!("{net}.{i}.weight")].clone();
            let bias = w[&format!("{net}.{i}.bias")].clone();
            match arch.batch_norm_index(k).filter(|_| k + 1 < linears) {
                Some(b) => fold_batch_norm(weight, bias, w, &format!("{net}.{b}")),
                None => (weight, bias),
            }
        })
        .collect();
    Ok(PackedMlp::new(&layers).with_isa(Isa::from_env()?))
}

/// PyTorch's BatchNorm1d epsilon.
const BATCH_NORM_EPS: f32 = 1e-5;

fn fold_batch_norm(
    mut weight: HostTensor,
    mut bias: HostTensor,
    w: &NamedTensors,
    prefix: &str,
) -> (HostTensor, HostTensor) {
    let get = |p: &str| &w[&format!("{prefix}.{p}")].data;
    let (gamma, beta, mean, var) =
        (get("weight"), get("bias"), get("running_mean"), get("running_var"));
    let inputs = weight.shape[1];
    for o in 0..weight.shape[0] {
        let scale = gamma[o] / (var[o] + BATCH_NORM_EPS).sqrt();
        weight.data[o * inputs..(o + 1) * inputs].iter_mut().for_each(|v| *v *= scale);
        bias.data[o] = (bias.data[o] - mean[o]) * scale + beta[o];
    }
    (weight, bias)
}

/// The decoder's serving kernel, on the instruction set [`kernels::KERNEL_ENV`] names (by default
/// the best this CPU supports). The weights must have passed `weights::check_against(arch, ..)`.
pub fn decoder_kernel(arch: &ArchSpec, w: &NamedTensors) -> Result<PackedMlp, KernelError> {
    mlp_kernel(arch, "decoder", arch.decoder_linears().len(), w)
}

/// The encoder's kernel (its output is mean | log-variance), as [`decoder_kernel`].
pub fn encoder_kernel(arch: &ArchSpec, w: &NamedTensors) -> Result<PackedMlp, KernelError> {
    mlp_kernel(arch, "encoder", arch.encoder_linears().len(), w)
}

/// The latent bank of standardised training hands `[n, 114]` (with their standardised conditions
/// `[n, 30]`, which only an encoder that sees the condition reads): one posterior per hand.
pub fn encode_latent_bank(
    arch: &ArchSpec,
    w: &NamedTensors,
    hands_std: &[f32],
    conds_std: &[f32],
) -> Result<latent_bank::LatentBank, KernelError> {
    let n = hands_std.len() / arch.hand_dim;
    let input: Vec<f32> = match arch.encoder_sees_condition {
        true => hands_std
            .chunks_exact(arch.hand_dim)
            .zip(conds_std.chunks_exact(arch.condition_dim))
            .flat_map(|(h, c)| h.iter().chain(c))
            .copied()
            .collect(),
        false => hands_std.to_vec(),
    };
    let mut out = Vec::new();
    encoder_kernel(arch, w)?.forward(&input, n, &mut Scratch::default(), &mut out);
    Ok(latent_bank::LatentBank::from_encoder_output(&out, arch.latent_dim))
}
