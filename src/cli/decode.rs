//! `grasp_pose_gen decode`: the decoder alone, on latent and condition vectors in standardised units.

use std::path::{Path, PathBuf};

use anyhow::bail;

use crate::model::arch::ArchSpec;
use crate::model::kernels::Scratch;
use crate::model::weights::{load_safetensors, save_safetensors, HostTensor, NamedTensors};
use crate::model_dir::import::load_any;

/// Run a model's decoder on latent vectors z [N, latent] and conditions c [N, condition] read from a
/// safetensors file; write the decoded hands, `decoded` [N, hand], in standardised units.
#[derive(clap::Args, Debug)]
pub struct DecodeArgs {
    /// A model directory, or a PyTorch checkpoint (.pth) whose architecture is inferred.
    #[arg(long)]
    pub model: PathBuf,
    /// Safetensors file with tensors `z` and `c`.
    #[arg(long)]
    pub input: PathBuf,
    /// Safetensors file to write with tensor `decoded`.
    #[arg(long)]
    pub output: PathBuf,
    /// Threads for the decoding kernel.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
}

pub fn run(args: DecodeArgs) -> anyhow::Result<()> {
    if args.threads == 0 {
        bail!("--threads must be at least 1");
    }
    let (arch, weights) = load_any(&args.model)?;
    let inputs = load_safetensors(&args.input)?;
    let (rows, stacked) = decoder_input(&args.input, &inputs, &arch)?;
    let decoder = crate::model::decoder_kernel(&arch, &weights)?;
    let mut decoded = Vec::new();
    decoder.forward(&stacked, rows, &mut Scratch::with_threads(args.threads), &mut decoded);
    let mut out = NamedTensors::new();
    out.insert("decoded".into(), HostTensor::new(vec![rows, arch.hand_dim], decoded));
    save_safetensors(&out, &args.output)?;
    println!("decoded {rows} rows with {} into {}", arch.name, args.output.display());
    Ok(())
}

/// The decoder's input rows `z | c`, after checking both tensors against the model.
fn decoder_input(
    file: &Path,
    inputs: &NamedTensors,
    arch: &ArchSpec,
) -> anyhow::Result<(usize, Vec<f32>)> {
    let z = matrix(file, inputs, "z", arch.latent_dim, "the model's latent size")?;
    let c = matrix(file, inputs, "c", arch.condition_dim, "the model's condition size")?;
    let rows = z.shape[0];
    if c.shape[0] != rows {
        bail!("{}: tensor c has {} rows but tensor z has {rows}", file.display(), c.shape[0]);
    }
    let mut stacked = Vec::with_capacity(rows * arch.decoder_input_dim());
    for (zr, cr) in
        z.data.chunks_exact(arch.latent_dim).zip(c.data.chunks_exact(arch.condition_dim))
    {
        stacked.extend_from_slice(zr);
        stacked.extend_from_slice(cr);
    }
    Ok((rows, stacked))
}

fn matrix<'a>(
    file: &Path,
    inputs: &'a NamedTensors,
    name: &str,
    cols: usize,
    what: &str,
) -> anyhow::Result<&'a HostTensor> {
    let Some(t) = inputs.get(name) else {
        bail!("{}: tensor {name} is missing (expected [N, {cols}])", file.display());
    };
    if t.shape.len() != 2 || t.shape[1] != cols {
        bail!(
            "{}: tensor {name}: expected shape [N, {cols}] ({what}), found {:?}",
            file.display(),
            t.shape
        );
    }
    if let Some(i) = t.data.iter().position(|v| !v.is_finite()) {
        bail!("{}: tensor {name}: value {i} is not finite", file.display());
    }
    Ok(t)
}
