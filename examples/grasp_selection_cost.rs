//! What judging, ranking, refining and the approach cone cost per request, on the held-out frames
//! of a model (one thread, the node's decode path).
//!
//!     cargo run --release --example grasp_selection_cost -- MODEL_DIR DATA.safetensors [K]
//!
//! For every 4th test frame (K = 16 unless given), timed per request:
//! - `decode`: the K grasps as the node draws them (K medoids of 2K draws, `GraspModel::sample`);
//! - `judge`: measuring and scoring those K against the box (`quality::judge`) and ranking them;
//! - `refine 5`: the same with 5 refinement steps per grasp;
//! - `cone xM`: decoding K x M draws, judging them and keeping the best K inside the cone of the
//!   camera's -z (HO-3D's viewing direction) and 60 degrees (`quality::ranking::select_in_cone`).
//!
//! Figures are mean, median and 99th percentile in microseconds; on a loaded machine they are noisy.

use std::path::Path;
use std::time::Instant;

use anyhow::{anyhow, bail, Context};

use grasp_pose_gen::data::prepared::PreparedSet;
use grasp_pose_gen::data::split::rebuild;
use grasp_pose_gen::layout::{condition, NUM_JOINTS};
use grasp_pose_gen::model::kernels::Scratch;
use grasp_pose_gen::model_dir::quality_calibration::read_quality_calibration;
use grasp_pose_gen::quality::ranking::{select, select_in_cone, ApproachCone};
use grasp_pose_gen::quality::{judge, scores};
use grasp_pose_gen::sampler::{video_stamp, GraspModel, DEFAULT_OVERSAMPLE};

const FRAME_STEP: usize = 4;
const CONE_OVERSAMPLES: [usize; 2] = [4, 8];

fn main() -> std::process::ExitCode {
    match run() {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// Mean, median and 99th percentile (µs) of some durations (s).
fn summary(mut seconds: Vec<f64>) -> String {
    seconds.sort_by(f64::total_cmp);
    let at = |q: f64| 1e6 * seconds[((seconds.len() - 1) as f64 * q).round() as usize];
    format!(
        "{:>9.0} {:>9.0} {:>9.0}",
        1e6 * seconds.iter().sum::<f64>() / seconds.len() as f64,
        at(0.5),
        at(0.99)
    )
}

fn run() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (Some(model_dir), Some(data)) = (args.first(), args.get(1)) else {
        bail!("usage: grasp_selection_cost MODEL_DIR DATA.safetensors [K]");
    };
    let k: usize = args
        .get(2)
        .map(|v| v.parse())
        .transpose()
        .context("K must be a whole number")?
        .unwrap_or(16)
        .max(1);
    let model = GraspModel::load(Path::new(model_dir))?;
    let calibration = read_quality_calibration(Path::new(model_dir))?;
    let set = PreparedSet::load(Path::new(data))?;
    let record = model
        .config()
        .provenance
        .split
        .as_ref()
        .ok_or_else(|| anyhow!("{model_dir}: config.json records no split"))?;
    let sequences: Vec<&str> = set.frames.iter().map(|f| f.sequence.as_str()).collect();
    let split = rebuild(record, &sequences).map_err(|e| anyhow!("{data}: {e}"))?;
    let conds = set.condition_matrix();
    let cone = ApproachCone::new([0.0, 0.0, -1.0], 60.0)?.expect("a non-zero direction");
    let mut scratch = Scratch::default();
    let (mut decode, mut judged, mut refined) = (Vec::new(), Vec::new(), Vec::new());
    let mut coned: Vec<Vec<f64>> = vec![Vec::new(); CONE_OVERSAMPLES.len()];
    for (n, &r) in split.test.iter().step_by(FRAME_STEP).enumerate() {
        let cond = &conds[r * condition::DIM..(r + 1) * condition::DIM];
        let stamp = video_stamp(0, n as u32);
        let t = Instant::now();
        let hands = model.sample(cond, 0, stamp, k, DEFAULT_OVERSAMPLE, &mut scratch);
        decode.push(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let grasps = judge(hands.clone(), cond, calibration.as_ref(), 0);
        let order = select(scores(&grasps).as_deref(), true, 0.0, grasps.len())?;
        judged.push(t.elapsed().as_secs_f64());
        std::hint::black_box(order);
        let t = Instant::now();
        std::hint::black_box(judge(hands, cond, calibration.as_ref(), 5));
        refined.push(t.elapsed().as_secs_f64());
        for (m, times) in CONE_OVERSAMPLES.iter().zip(&mut coned) {
            let t = Instant::now();
            let latents = model.latents(0, stamp, k * m);
            let decoded = model.decode_standardised(
                &model.standardised_condition(cond),
                &latents,
                &mut scratch,
            );
            let draws =
                judge(model.hands_in_camera_frame(cond, decoded), cond, calibration.as_ref(), 0);
            let joints: Vec<[[f32; 3]; NUM_JOINTS]> = draws.iter().map(|g| g.hand.joints).collect();
            std::hint::black_box(select_in_cone(&joints, scores(&draws).as_deref(), &cone, k));
            times.push(t.elapsed().as_secs_f64());
        }
    }
    println!(
        "{} requests of K = {k} ({}; calibration: {})",
        decode.len(),
        model.model_id(),
        if calibration.is_some() { "yes" } else { "no" }
    );
    println!("{:<22} {:>9} {:>9} {:>9}", "microseconds", "mean", "median", "p99");
    println!("{:<22} {}", format!("decode ({} draws)", k * DEFAULT_OVERSAMPLE), summary(decode));
    println!("{:<22} {}", "judge + rank", summary(judged));
    println!("{:<22} {}", "refine 5 + judge", summary(refined));
    for (m, times) in CONE_OVERSAMPLES.iter().zip(coned) {
        println!("{:<22} {}", format!("cone x{m} ({} draws)", k * m), summary(times));
    }
    Ok(())
}
