//! How near the grasps a model learns from come to its held-out hands: the ceiling that the
//! resized-box augmentation sets, measured apart from any model.
//!
//!     cargo run --release --example augmentation_ceiling -- DATA.safetensors MODEL_DIR [EVERY]
//!
//! For each test sequence of the model's split (every 5th frame), the training hands (every
//! EVERY-th frame, 3 unless given) are moved onto the test object's box as training moves them
//! (`grasp_transfer::move_to_box`, the slide fitted on the training rows), and three MPJPE figures
//! are printed against the held-out frames:
//! - `nearest`: the nearest of all the moved hands, what unlimited samples could reach;
//! - `strat16`: the best of 16 moved hands, one from each of 16 equal strata of the training rows
//!   as the sampler picks its bank entries (a perfect decoder of 16 plain bank draws; mean of 200);
//! - `medoids16`: the best of the 16 k-medoids representatives of all the moved hands
//!   (`sampler::representatives`), a fixed 16 for that box: what 16 well-spread samples of the
//!   augmented training set could get.
//!
//! Compare `eval`'s `mpjpe_mm_best_of_k` of the model, and `tools/synth/generator_floor.py` (16
//! hands of the generator itself) on a synthetic set.

use std::path::Path;

use anyhow::{anyhow, bail, Context};
use grasp_pose_gen::data::features::to_model_frame;
use grasp_pose_gen::data::features::FeatureFrame;
use grasp_pose_gen::data::grasp_transfer::{move_to_box, FacePlacement};
use grasp_pose_gen::data::prepared::PreparedSet;
use grasp_pose_gen::data::split::rebuild;
use grasp_pose_gen::eval::mpjpe_mm;
use grasp_pose_gen::geometry::half_extents;
use grasp_pose_gen::sampler::{representatives, GraspModel, HandSample};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SAMPLES: usize = 16;
const STRATIFIED_DRAWS: usize = 200;
const TEST_FRAME_STEP: usize = 5;

/// The figures of one test sequence, summed over its frames.
#[derive(Default)]
struct Sums {
    frames: usize,
    nearest: f64,
    stratified: f64,
    medoids: f64,
}

impl Sums {
    fn add(&mut self, other: &Sums) {
        self.frames += other.frames;
        self.nearest += other.nearest;
        self.stratified += other.stratified;
        self.medoids += other.medoids;
    }

    fn line(&self) -> String {
        let n = self.frames as f64;
        format!(
            "nearest {:6.1}  strat16 {:6.1}  medoids16 {:6.1} mm",
            self.nearest / n,
            self.stratified / n,
            self.medoids / n
        )
    }
}

/// The smallest of `distances` at the indices `candidates`.
fn best_of(distances: &[f64], candidates: impl Iterator<Item = usize>) -> f64 {
    candidates.map(|c| distances[c]).fold(f64::INFINITY, f64::min)
}

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn run() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(data), Some(model_dir)) = (args.first(), args.get(1)) else {
        bail!("usage: augmentation_ceiling DATA.safetensors MODEL_DIR [EVERY]");
    };
    let every: usize = args
        .get(2)
        .map(|v| v.parse())
        .transpose()
        .context("EVERY must be a whole number")?
        .unwrap_or(3)
        .max(1);
    let set = PreparedSet::load(Path::new(data))?;
    let model = GraspModel::load(Path::new(model_dir))?;
    if model.config().features.frame != FeatureFrame::Object {
        bail!("{model_dir}: the grasp move works in the object frame; this model is in the camera frame");
    }
    let record = model
        .config()
        .provenance
        .split
        .as_ref()
        .ok_or_else(|| anyhow!("{model_dir}: config.json records no split"))?;
    let sequences: Vec<&str> = set.frames.iter().map(|f| f.sequence.as_str()).collect();
    let split = rebuild(record, &sequences).map_err(|e| anyhow!("{data}: {e}"))?;

    let rows: Vec<(Vec<f32>, Vec<f32>)> = (0..set.len())
        .map(|i| {
            to_model_frame(FeatureFrame::Object, &set.hand_vector(i), &set.condition_vector(i))
        })
        .collect();
    let placement =
        FacePlacement::fit(split.train.iter().map(|&r| (&rows[r].0[..], half_extents(&rows[r].1))));
    let sources: Vec<usize> = split.train.iter().copied().step_by(every).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let mut total = Sums::default();
    println!(
        "{} training hands moved onto each test box; {} test sequences",
        sources.len(),
        record.test_sequences.len()
    );
    for sequence in &record.test_sequences {
        let frames: Vec<usize> = split
            .test
            .iter()
            .copied()
            .filter(|&r| &set.frames[r].sequence == sequence)
            .step_by(TEST_FRAME_STEP)
            .collect();
        let Some(&first) = frames.first() else { continue };
        let to = half_extents(&rows[first].1);
        let moved: Vec<HandSample> = sources
            .iter()
            .map(|&r| {
                HandSample::from_vector(&move_to_box(
                    &rows[r].0,
                    half_extents(&rows[r].1),
                    to,
                    &placement,
                ))
            })
            .collect();
        let medoids = representatives(&moved, SAMPLES);
        let stratum = moved.len() / SAMPLES;
        let draws: Vec<Vec<usize>> = (0..STRATIFIED_DRAWS)
            .map(|_| (0..SAMPLES).map(|k| k * stratum + rng.gen_range(0..stratum.max(1))).collect())
            .collect();
        let mut sums = Sums { frames: frames.len(), ..Sums::default() };
        for &f in &frames {
            // each moved hand's distance to this frame once; the three figures pick among them
            let distances: Vec<f64> =
                moved.iter().map(|m| mpjpe_mm(&m.joints, &rows[f].0, false)).collect();
            sums.nearest += best_of(&distances, 0..moved.len());
            sums.medoids += best_of(&distances, medoids.iter().copied());
            sums.stratified +=
                draws.iter().map(|d| best_of(&distances, d.iter().copied())).sum::<f64>()
                    / STRATIFIED_DRAWS as f64;
        }
        println!("{sequence:<8} {:<22} {}", set.frames[first].object, sums.line());
        total.add(&sums);
    }
    println!("{:<31} {}", "all", total.line());
    Ok(())
}
