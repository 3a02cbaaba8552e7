//! `grasp_pose_gen eval`: scores a model on the held-out part of the split recorded in it.

use std::path::PathBuf;

use anyhow::anyhow;

use crate::data::prepared::PreparedSet;
use crate::data::split::SplitPart;
use crate::eval::{
    evaluate_part, EvalOptions, EvalReport, Figures, QualityFigures, DEFAULT_APPROACH_OVERSAMPLE,
};
use crate::model_dir::quality_calibration::read_quality_calibration;
use crate::quality::ranking::ApproachCone;
use crate::sampler::{GraspModel, DEFAULT_OVERSAMPLE};

/// Evaluate a model on a prepared file: by default on the test part of the split recorded in the
/// model (rebuilt on this file). K samples per frame are drawn with the latents the node would draw
/// for the frame's video stamp (`--seed` is the node's `seed` parameter), from the model's latent
/// bank unless `--latents standard`. Beside the MPJPE figures: penetration, fingertip contact,
/// k-means diversity and the anatomical share, for the samples and for the ground-truth hands of
/// the same frames; with a quality calibration, the top-ranked grasp against a random one.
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
    /// Steps of rigid refinement applied to every sample before it is measured (0: none).
    #[arg(long, default_value_t = 0)]
    pub refine_steps: usize,
    /// Measure the share of samples whose approach (wrist to palm centre) lies within this cone:
    /// its direction, in the data's camera frame (HO-3D's: x right, y up, the camera looking
    /// along -z), as x,y,z; also selects grasps inside it from more draws.
    #[arg(long, value_name = "X,Y,Z", value_delimiter = ',', allow_hyphen_values = true)]
    pub approach_direction: Option<Vec<f64>>,
    /// The cone's half-angle (degrees).
    #[arg(long, default_value_t = 60.0)]
    pub approach_max_angle: f64,
    /// Draws per sample decoded to select within the cone.
    #[arg(long, default_value_t = DEFAULT_APPROACH_OVERSAMPLE)]
    pub approach_oversample: usize,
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
    anyhow::ensure!(a.approach_oversample > 0, "--approach-oversample must be at least 1");
    let model = match a.latents {
        Latents::Bank => GraspModel::load(&a.model)?,
        Latents::Standard => GraspModel::load(&a.model)?.with_standard_prior(),
    };
    let calibration = read_quality_calibration(&a.model)?;
    let approach = match &a.approach_direction {
        Some(d) if d.len() != 3 => {
            anyhow::bail!("--approach-direction takes three values, x,y,z; got {}", d.len())
        }
        Some(d) => ApproachCone::new([d[0], d[1], d[2]], a.approach_max_angle)
            .map_err(|e| anyhow!("--approach-direction / --approach-max-angle: {e}"))?,
        None => None,
    };
    let opts = EvalOptions {
        refine_steps: a.refine_steps,
        approach,
        approach_oversample: a.approach_oversample,
        ..EvalOptions::new(a.samples, a.oversample, a.seed)
    };
    let set = PreparedSet::load(&a.data)?;
    let report = evaluate_part(&model, calibration.as_ref(), &set, a.split, &opts)
        .map_err(|e| anyhow!("{}: {e}", a.data.display()))?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print_tables(&report);
    }
    Ok(())
}

fn row(name: &str, f: &Figures) -> String {
    format!(
        "{name:<22} {:>6} {:>8.4} {:>8.4} {:>9.1} {:>9.1} {:>9.1} {:>8.1} {:>10.1}",
        f.frames,
        f.std_mse,
        f.std_mae,
        f.mpjpe_mm_k1,
        f.mpjpe_mm_best_of_k,
        f.root_rel_mpjpe_mm_k1,
        f.pose_error_deg_k1,
        f.mean_pose_mpjpe_mm
    )
}

fn quality_row(name: &str, who: &str, q: &QualityFigures) -> String {
    let anatomical = q.anatomical_share.map_or("-".to_string(), |s| format!("{:.2}", s));
    format!(
        "{name:<22} {who:<6} {:>7.1} {:>7.2} {:>8.2} {:>8.2} {:>8.2} {:>8} {:>8.2} {:>8.1}",
        q.penetration_mm_mean,
        q.penetration_share_over_5mm,
        q.contact_fingertips_mean,
        q.contact_share_two_with_thumb,
        q.thumb_opposed_share,
        anatomical,
        q.diversity_entropy,
        q.diversity_cluster_size_mm
    )
}

fn print_tables(r: &EvalReport) {
    let draws = match r.oversample {
        1 => "independent draws".to_string(),
        n => format!("medoids of {} draws", n * r.k),
    };
    let refined = match r.refine_steps {
        0 => String::new(),
        n => format!(", refined ({n} steps)"),
    };
    println!("{} part, K = {} ({draws}; latents: {}{refined}), seed {} (millimetres, degrees; std = standardised units)", r.part, r.k, r.latents, r.seed);
    println!(
        "{:<22} {:>6} {:>8} {:>8} {:>9} {:>9} {:>9} {:>8} {:>10}",
        "object",
        "frames",
        "std_mse",
        "std_mae",
        "mpjpe_k1",
        "best_of_k",
        "root_rel",
        "pose_deg",
        "mean_pose"
    );
    for (object, f) in &r.per_object {
        println!("{}", row(object, f));
    }
    println!("{}", row("all", &r.all));
    println!("(mean-pose baseline from the {})", r.mean_pose_from);
    println!();
    println!("grasps against the object's box: gen = the K samples, truth = the ground-truth hands of the same frames");
    println!(
        "{:<22} {:<6} {:>7} {:>7} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}",
        "object",
        "hands",
        "pen_mm",
        ">5mm",
        "contacts",
        "2+thumb",
        "opposed",
        "anatom",
        "div_ent",
        "div_mm"
    );
    for (object, f) in r.per_object.iter().chain([(&"all".to_string(), &r.all)]) {
        println!("{}", quality_row(object, "gen", &f.generated));
        println!("{}", quality_row("", "truth", &f.ground_truth));
    }
    println!("(pen_mm: mean deepest penetration; >5mm: share deeper; contacts: mean fingertips within 5 mm of the box; 2+thumb: share with two or more, the thumb one of them; div: k-means entropy and mean cluster size in mm, 20 clusters on the box-frame joints)");
    if !r.calibrated {
        println!("\nthe model has no quality calibration (quality_calibration.json): no scores, no ranking figures, no anatomical check");
    }
    print_ranking(r);
    print_approach(r);
}

fn print_ranking(r: &EvalReport) {
    let Some(all) = &r.all.ranking else { return };
    println!();
    println!("the score's evidence: the top-ranked of each frame's K against a random one (the mean over the K)");
    println!(
        "{:<22} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9} {:>9}",
        "object",
        "mpjpe_top",
        "mpjpe_rnd",
        "cont_top",
        "cont_rnd",
        "2+th_top",
        "2+th_rnd",
        ">5mm_top",
        ">5mm_rnd",
        "top4_2+th"
    );
    for (object, f) in r.per_object.iter().chain([(&"all".to_string(), &r.all)]) {
        if let Some(k) = &f.ranking {
            println!(
                "{object:<22} {:>9.1} {:>9.1} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.2} {:>9.2}",
                k.top_mpjpe_mm, k.random_mpjpe_mm, k.top_contact_fingertips_mean, k.random_contact_fingertips_mean, k.top_share_two_with_thumb,
                k.random_share_two_with_thumb, k.top_penetration_share_over_5mm, k.random_penetration_share_over_5mm, k.top4_share_two_with_thumb
            );
        }
    }
    println!("(mean score: top {:.2}, random {:.2})", all.top_score_mean, all.random_score_mean);
}

fn print_approach(r: &EvalReport) {
    let (Some(a), Some(d), Some(angle)) =
        (&r.all.approach, r.approach_direction, r.approach_max_angle_deg)
    else {
        return;
    };
    println!();
    println!("approach cone: direction ({:.3}, {:.3}, {:.3}), {angle} degrees; constrained from {} draws per frame", d[0], d[1], d[2], a.draws);
    println!(
        "{:<22} {:>12} {:>12} {:>8} {:>14}",
        "object", "inside_free", "inside_cone", "short", "cone_best_of_k"
    );
    for (object, f) in r.per_object.iter().chain([(&"all".to_string(), &r.all)]) {
        if let Some(a) = &f.approach {
            println!(
                "{object:<22} {:>12.2} {:>12.2} {:>8.2} {:>14.1}",
                a.share_inside_unconstrained,
                a.share_inside_constrained,
                a.share_frames_short,
                a.constrained_mpjpe_mm_best_of_k
            );
        }
    }
    println!("(inside_free: share of the K as drawn inside the cone; inside_cone: of the K places, share filled from inside it; short: frames with fewer than K inside)");
}
