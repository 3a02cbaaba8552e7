//! `grasp_pose_gen import-pth`: a PyTorch checkpoint of the dissertation into a model directory.

use std::path::PathBuf;

use anyhow::{bail, Context};

use crate::model::arch::ARCH_NAMES;
use crate::model_dir::import::{describe, read_checkpoint};
use crate::model_dir::CONFIG_FILE;

/// Import a PyTorch state-dict checkpoint (.pth) of the dissertation into a model directory.
///
/// The architecture is inferred from the tensor shapes (or checked against --arch). The author's
/// scalers were never published, so the imported model decodes in standardised units (`decode`)
/// but cannot generate hands in metres (`generate` refuses it).
#[derive(clap::Args, Debug)]
pub struct ImportPthArgs {
    /// The checkpoint, as saved by torch.save(model.state_dict(), ...).
    #[arg(long)]
    pub pth: PathBuf,
    /// Require this architecture.
    #[arg(long, value_parser = clap::builder::PossibleValuesParser::new(ARCH_NAMES))]
    pub arch: Option<String>,
    /// The model directory to write (config.json + model.safetensors).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace a model directory that already exists.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: ImportPthArgs) -> anyhow::Result<()> {
    let existing = args.out.join(CONFIG_FILE);
    if existing.exists() && !args.force {
        bail!(
            "{} already holds a model ({} exists); pass --force to replace it",
            args.out.display(),
            existing.display()
        );
    }
    let checkpoint = read_checkpoint(&args.pth, args.arch.as_deref())?;
    println!("{}", describe(&checkpoint.arch));
    let tensors = checkpoint.weights.len();
    let bundle = checkpoint.into_bundle(&args.pth);
    bundle
        .save(&args.out)
        .with_context(|| format!("cannot write the model directory {}", args.out.display()))?;
    println!(
        "model_id {}: {tensors} tensors written to {} (no scalers: standardised units only)",
        bundle.config.model_id,
        args.out.display()
    );
    Ok(())
}
