//! `grasp_pose_gen eval`: scores a model on the held-out part of the split recorded in it.

use std::path::PathBuf;

use anyhow::anyhow;

use crate::data::prepared::PreparedSet;
use crate::data::split::SplitPart;
use crate::eval::{evaluate_part, EvalReport, Figures};
use crate::sampler::{GraspModel, DEFAULT_OVERSAMPLE};

/// Evaluate a model on a prepared file: by default on the test part of the split recorded in the
/// model (rebuilt on this file). K samples per frame are drawn with the latents the node would draw
/// for the frame's video stamp (`--seed` is the node's `seed` parameter), from the model's latent
/// bank unless `--latents standard`.
#[derive(clap::Args, Debug)]
pub struct EvalArgs {
    /// Model directory.
    #[arg(long, value_name = "DIR")]
    pub model: PathBuf,
    /// Prepared feature file (from `prepare`).
    #[arg(long, value_name = "FILE.safetensors")]
    pub data: PathBuf,
    /// Part of the model's split to score; `all` scores every frame (for a set the model never saw).
    #[arg(long, value_enum, default_value_t = SplitPart::Test)]
    pub split: SplitPart,
    /// Samples per frame (K of best-of-K).
    #[arg(long, default_value_t = 16)]
    pub samples: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Draws per sample: the K samples are representatives of K x oversample draws, as the
    /// node's `oversample` parameter makes them (1: K independent draws).
    #[arg(long, default_value_t = DEFAULT_OVERSAMPLE)]
    pub oversample: usize,
    /// Where the samples' latents come from: `bank`, the model's bank of training posteriors (what
    /// the node draws; N(0, I) for a model without one), or `standard`, N(0, I) always.
    #[arg(long, value_enum, default_value_t = Latents::Bank)]
    pub latents: Latents,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Latents {
    Bank,
    Standard,
}

pub fn run(a: EvalArgs) -> anyhow::Result<()> {
    anyhow::ensure!(a.samples > 0, "--samples must be at least 1");
    anyhow::ensure!(a.oversample > 0, "--oversample must be at least 1");
    let model = match a.latents {
        Latents::Bank => GraspModel::load(&a.model)?,
        Latents::Standard => GraspModel::load(&a.model)?.with_standard_prior(),
    };
    let set = PreparedSet::load(&a.data)?;
    let report = evaluate_part(&model, &set, a.split, a.samples, a.oversample, a.seed).map_err(|e| anyhow!("{}: {e}", a.data.display()))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_table(&report);
    }
    Ok(())
}

fn row(name: &str, f: &Figures) -> String {
    format!(
        "{name:<22} {:>6} {:>8.4} {:>8.4} {:>9.1} {:>9.1} {:>9.1} {:>8.1} {:>10.1}",
        f.frames, f.std_mse, f.std_mae, f.mpjpe_mm_k1, f.mpjpe_mm_best_of_k, f.root_rel_mpjpe_mm_k1, f.pose_error_deg_k1, f.mean_pose_mpjpe_mm
    )
}

fn print_table(r: &EvalReport) {
    let draws = match r.oversample {
        1 => "independent draws".to_string(),
        n => format!("medoids of {} draws", n * r.k),
    };
    println!("{} part, K = {} ({draws}; latents: {}), seed {} (millimetres, degrees; std = standardised units)", r.part, r.k, r.latents, r.seed);
    println!(
        "{:<22} {:>6} {:>8} {:>8} {:>9} {:>9} {:>9} {:>8} {:>10}",
        "object", "frames", "std_mse", "std_mae", "mpjpe_k1", "best_of_k", "root_rel", "pose_deg", "mean_pose"
    );
    for (object, f) in &r.per_object {
        println!("{}", row(object, f));
    }
    println!("{}", row("all", &r.all));
    println!("(mean-pose baseline from the {})", r.mean_pose_from);
}
