//! Evaluation on the held-out part of a model's split: the dissertation's metric (standardised MSE
//! and MAE of one prior sample per frame) and the figures users need, in millimetres and degrees.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::data::features::to_model_frame;
use crate::data::prepared::PreparedSet;
use crate::data::split::{rebuild, Split, SplitPart};
use crate::geometry::rotation_angle_between;
use crate::layout::{condition, hand, NUM_JOINTS};
use crate::model::kernels::Scratch;
use crate::sampler::{effective_oversample, video_stamp, GraspModel, HandSample};

/// One evaluated frame: its raw camera-frame hand and condition, and what identifies it.
pub struct EvalFrame<'a> {
    pub hand_cam: &'a [f32],
    pub cond_cam: &'a [f32],
    pub sequence: &'a str,
    pub object: &'a str,
    pub frame_number: u32,
}

/// The figures of a set of frames.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Figures {
    pub std_mse: f64,
    pub std_mae: f64,
    pub mpjpe_mm_k1: f64,
    pub mpjpe_mm_best_of_k: f64,
    pub root_rel_mpjpe_mm_k1: f64,
    pub pose_error_deg_k1: f64,
    pub mean_pose_mpjpe_mm: f64,
    pub frames: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    #[serde(flatten)]
    pub all: Figures,
    pub k: usize,
    /// Prior draws per sample: the `k` samples were representatives of `k * oversample` draws.
    pub oversample: usize,
    pub seed: u64,
    /// Where the latents of the `k` samples came from: `a bank of N training posteriors` or `N(0, I)`
    /// (the one-sample std_mse and std_mae always use z ~ N(0, I), as the dissertation did).
    pub latents: String,
    /// Which part of the model's split was scored (`test`, `val`, `train` or `all`).
    pub part: String,
    /// Where the mean-pose baseline's mean comes from: `train part`, or `evaluated frames` when
    /// the data file is not the one the model was trained on.
    pub mean_pose_from: String,
    pub per_object: BTreeMap<String, Figures>,
}

/// Sums of per-frame errors, turned into means at the end.
#[derive(Default, Clone)]
struct Sums {
    sq: f64,
    abs: f64,
    values: usize,
    k1: f64,
    best: f64,
    root_rel: f64,
    pose_deg: f64,
    mean_pose: f64,
    frames: usize,
}

impl Sums {
    fn add(&mut self, o: &Sums) {
        self.sq += o.sq;
        self.abs += o.abs;
        self.values += o.values;
        self.k1 += o.k1;
        self.best += o.best;
        self.root_rel += o.root_rel;
        self.pose_deg += o.pose_deg;
        self.mean_pose += o.mean_pose;
        self.frames += o.frames;
    }

    fn figures(&self) -> Figures {
        let f = self.frames.max(1) as f64;
        Figures {
            std_mse: self.sq / self.values.max(1) as f64,
            std_mae: self.abs / self.values.max(1) as f64,
            mpjpe_mm_k1: self.k1 / f,
            mpjpe_mm_best_of_k: self.best / f,
            root_rel_mpjpe_mm_k1: self.root_rel / f,
            pose_error_deg_k1: self.pose_deg / f,
            mean_pose_mpjpe_mm: self.mean_pose / f,
            frames: self.frames,
        }
    }
}

/// Mean per-joint distance in mm, optionally after moving both wrists to the origin.
pub fn mpjpe_mm(pred: &[[f32; 3]; NUM_JOINTS], truth: &[f32], root_relative: bool) -> f64 {
    let t = |j: usize, k: usize| truth[hand::JOINTS.start + 3 * j + k] as f64;
    let mut sum = 0.0;
    for (j, p) in pred.iter().enumerate() {
        let d: f64 = (0..3)
            .map(|k| {
                let (pr, tr) = if root_relative { (p[k] as f64 - pred[0][k] as f64, t(j, k) - t(0, k)) } else { (p[k] as f64, t(j, k)) };
                (pr - tr).powi(2)
            })
            .sum();
        sum += d.sqrt();
    }
    1000.0 * sum / NUM_JOINTS as f64
}

/// Mean angle in degrees between predicted and true local joint rotations.
pub fn local_pose_error_deg(pred: &HandSample, truth: &[f32]) -> f64 {
    let local = hand::LOCAL_ROT;
    let n = local.len / 3;
    (0..n)
        .map(|j| {
            let at = local.start + 3 * j;
            let p = [pred.mano_pose[at], pred.mano_pose[at + 1], pred.mano_pose[at + 2]];
            let t = [truth[at], truth[at + 1], truth[at + 2]];
            rotation_angle_between(p, t).to_degrees()
        })
        .sum::<f64>()
        / n as f64
}

/// The mean camera-frame joints of the training frames: the "mean pose" baseline.
pub fn mean_joints(train_hands_cam: &[f32]) -> [[f32; 3]; NUM_JOINTS] {
    let mut acc = [[0f64; 3]; NUM_JOINTS];
    let rows = train_hands_cam.len() / hand::DIM;
    for h in train_hands_cam.chunks_exact(hand::DIM) {
        for (j, a) in acc.iter_mut().enumerate() {
            for k in 0..3 {
                a[k] += h[hand::JOINTS.start + 3 * j + k] as f64;
            }
        }
    }
    acc.map(|a| a.map(|v| (v / rows.max(1) as f64) as f32))
}

/// Scores the `k` samples per frame the node publishes for it: representatives of `k * oversample`
/// prior draws (see [`GraspModel::sample`]), with the latents the node draws for the frame's video
/// stamp (sequence ordinal in name order among the evaluated frames, 30 fps) and the node's seed.
/// The one-sample figures are those of sample 0, a plain prior draw.
pub fn evaluate(model: &GraspModel, frames: &[EvalFrame], k: usize, oversample: usize, seed: u64, baseline: &[[f32; 3]; NUM_JOINTS]) -> EvalReport {
    let k = k.max(1);
    let ordinals: BTreeMap<&str, usize> = {
        let mut names: Vec<&str> = frames.iter().map(|f| f.sequence).collect();
        names.sort_unstable();
        names.dedup();
        names.into_iter().enumerate().map(|(i, s)| (s, i)).collect()
    };
    let frame = model.config().features.frame;
    let mut scratch = Scratch::default();
    let mut per_object: BTreeMap<String, Sums> = BTreeMap::new();
    for f in frames {
        let (sec, nsec) = video_stamp(ordinals[f.sequence], f.frame_number);
        let hands = model.sample(f.cond_cam, seed, (sec, nsec), k, oversample, &mut scratch);
        let s = per_object.entry(f.object.to_string()).or_default();
        // the dissertation's metric: one z ~ N(0, I) against the truth, standardised, in the model's frame
        let (mut truth_std, _) = to_model_frame(frame, f.hand_cam, f.cond_cam);
        model.scalers().hand.standardise(&mut truth_std);
        for (p, t) in model.standard_draw_standardised(f.cond_cam, seed, (sec, nsec), &mut scratch).iter().zip(&truth_std) {
            s.sq += ((p - t) as f64).powi(2);
            s.abs += (p - t).abs() as f64;
        }
        s.values += hand::DIM;
        let errors: Vec<f64> = hands.iter().map(|h| mpjpe_mm(&h.joints, f.hand_cam, false)).collect();
        s.k1 += errors[0];
        s.best += errors.iter().copied().fold(f64::INFINITY, f64::min);
        s.root_rel += mpjpe_mm(&hands[0].joints, f.hand_cam, true);
        s.pose_deg += local_pose_error_deg(&hands[0], f.hand_cam);
        s.mean_pose += mpjpe_mm(baseline, f.hand_cam, false);
        s.frames += 1;
    }
    let mut all = Sums::default();
    per_object.values().for_each(|s| all.add(s));
    debug_assert!(frames.iter().all(|f| f.cond_cam.len() == condition::DIM));
    EvalReport {
        all: all.figures(),
        k,
        oversample: effective_oversample(k, oversample),
        seed,
        latents: model.latent_source(),
        part: String::new(),
        mean_pose_from: String::new(),
        per_object: per_object.into_iter().map(|(o, s)| (o, s.figures())).collect(),
    }
}

/// Evaluates a model on one part of the split recorded in it, rebuilt on a prepared set.
pub fn evaluate_part(model: &GraspModel, set: &PreparedSet, part: SplitPart, k: usize, oversample: usize, seed: u64) -> Result<EvalReport, String> {
    let sequences: Vec<&str> = set.frames.iter().map(|f| f.sequence.as_str()).collect();
    let recorded = model.config().provenance.split.as_ref().map(|r| rebuild(r, &sequences));
    let split = match (recorded, part) {
        (Some(Ok(split)), _) => split,
        // every frame, of a file the split does not fit: no training part to take a baseline from
        (_, SplitPart::All) => Split::default(),
        (Some(Err(e)), _) => return Err(e.to_string()),
        (None, _) => return Err("the model records no split (an imported checkpoint?): use --split all".into()),
    };
    let rows = split.part(part, set.len());
    if rows.is_empty() {
        return Err(format!("the {part:?} part of the model's split has no frames in this data file (use --split all for a file the model never saw)"));
    }
    let hands = set.hand_matrix();
    let conds = set.condition_matrix();
    let (baseline_rows, mean_pose_from) = if split.train.is_empty() { (&rows, "evaluated frames") } else { (&split.train, "train part") };
    let baseline = mean_joints(&baseline_rows.iter().flat_map(|&r| &hands[r * hand::DIM..(r + 1) * hand::DIM]).copied().collect::<Vec<f32>>());
    let frames = rows
        .iter()
        .map(|&r| {
            let f = &set.frames[r];
            let frame_number = f.frame.parse::<u32>().map_err(|_| format!("frame id {:?} of {} is not a number", f.frame, f.sequence))?;
            Ok(EvalFrame {
                hand_cam: &hands[r * hand::DIM..(r + 1) * hand::DIM],
                cond_cam: &conds[r * condition::DIM..(r + 1) * condition::DIM],
                sequence: &f.sequence,
                object: &f.object,
                frame_number,
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    let mut report = evaluate(model, &frames, k, oversample, seed, &baseline);
    report.part = format!("{part:?}").to_lowercase();
    report.mean_pose_from = mean_pose_from.into();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mpjpe_of_a_shifted_hand_is_the_shift() {
        let truth: Vec<f32> = (0..hand::DIM).map(|i| i as f32 * 0.001).collect();
        let mut pred = HandSample::from_vector(&truth).joints;
        pred.iter_mut().for_each(|p| p[1] += 0.01);
        assert!((mpjpe_mm(&pred, &truth, false) - 10.0).abs() < 1e-3);
        assert!(mpjpe_mm(&pred, &truth, true).abs() < 1e-3);
    }

    #[test]
    fn pose_error_is_zero_for_the_truth_and_grows_with_rotation() {
        let truth: Vec<f32> = (0..hand::DIM).map(|i| (i as f32 * 0.1).sin() * 0.5).collect();
        let same = HandSample::from_vector(&truth);
        assert!(local_pose_error_deg(&same, &truth) < 1e-3);
        let mut turned = same.clone();
        turned.mano_pose[3..].iter_mut().for_each(|v| *v += 0.05);
        assert!(local_pose_error_deg(&turned, &truth) > 1.0);
    }
}
