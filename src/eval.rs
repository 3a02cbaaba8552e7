//! Evaluation on the held-out part of a model's split: the dissertation's metric (standardised MSE
//! and MAE of one prior sample per frame), the figures users need, in millimetres and degrees, and
//! the grasp-synthesis field's figures (penetration, contact, diversity, anatomical share; see
//! `quality`) for the generated hands and for the ground-truth hands of the same frames, with the
//! evidence that the score ranks grasps usefully and the share of grasps inside an approach cone.

use std::collections::BTreeMap;

use serde::Serialize;

use crate::data::features::to_model_frame;
use crate::data::prepared::PreparedSet;
use crate::data::split::{rebuild, Split, SplitPart};
use crate::geometry::{rotation_angle_between, to_vec3, OrientedBox};
use crate::layout::{condition, hand, NUM_JOINTS};
use crate::model::kernels::Scratch;
use crate::model_dir::quality_calibration::QualityCalibration;
use crate::quality::diversity::{diversity, Diversity};
use crate::quality::ranking::{best_first, select_in_cone, ApproachCone};
use crate::quality::{assess, judge, scores as quality_scores, GraspQuality, JudgedGrasp};
use crate::sampler::{effective_oversample, video_stamp, GraspModel, HandSample};

/// One evaluated frame: its raw camera-frame hand and condition, and what identifies it.
pub struct EvalFrame<'a> {
    pub hand_cam: &'a [f32],
    pub cond_cam: &'a [f32],
    pub sequence: &'a str,
    pub object: &'a str,
    pub frame_number: u32,
}

/// What an evaluation samples and measures.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalOptions {
    /// Samples per frame (K of best-of-K).
    pub k: usize,
    /// Prior draws per sample (see [`GraspModel::sample`]).
    pub oversample: usize,
    pub seed: u64,
    /// Refinement steps applied to every sample ([`crate::quality::judge`]; 0: none).
    pub refine_steps: usize,
    /// An approach cone to measure the samples against, and to select draws with.
    pub approach: Option<ApproachCone>,
    /// Draws per published grasp decoded for the cone's selection.
    pub approach_oversample: usize,
}

impl EvalOptions {
    pub fn new(k: usize, oversample: usize, seed: u64) -> EvalOptions {
        EvalOptions {
            k,
            oversample,
            seed,
            refine_steps: 0,
            approach: None,
            approach_oversample: DEFAULT_APPROACH_OVERSAMPLE,
        }
    }
}

/// Draws per published grasp decoded by default when selecting within an approach cone.
pub const DEFAULT_APPROACH_OVERSAMPLE: usize = 4;

/// The field's figures of a set of grasps against their frames' boxes (`quality`).
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct QualityFigures {
    pub grasps: usize,
    /// Mean deepest penetration (mm), and the share of grasps deeper than 5 mm.
    pub penetration_mm_mean: f64,
    pub penetration_share_over_5mm: f64,
    /// Mean fingertips in contact, and the share with at least two, one of them the thumb.
    pub contact_fingertips_mean: f64,
    pub contact_share_two_with_thumb: f64,
    pub thumb_opposed_share: f64,
    /// Share within the training hands' bone and flexion ranges (absent without a calibration).
    pub anatomical_share: Option<f64>,
    /// k-means diversity of the grasps' joints in their box frames ([`crate::quality::diversity`]):
    /// entropy (nats) and mean cluster size (mm).
    pub diversity_entropy: f64,
    pub diversity_cluster_size_mm: f64,
}

/// Whether the score means something: the top-ranked grasp of each frame against a random one of
/// its K (the mean over the K, a random pick's expectation). Present with a calibration only.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct RankingFigures {
    pub top_mpjpe_mm: f64,
    pub random_mpjpe_mm: f64,
    pub top_contact_fingertips_mean: f64,
    pub random_contact_fingertips_mean: f64,
    pub top_share_two_with_thumb: f64,
    pub random_share_two_with_thumb: f64,
    pub top_penetration_share_over_5mm: f64,
    pub random_penetration_share_over_5mm: f64,
    /// Share of the 4 best-ranked grasps of a frame with two-finger contact (thumb and another).
    pub top4_share_two_with_thumb: f64,
    pub top_score_mean: f64,
    pub random_score_mean: f64,
}

/// The approach cone: how many samples lie inside it as drawn, and as selected within it.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct ApproachFigures {
    /// Share of the K samples (as the node draws them without the constraint) inside the cone.
    pub share_inside_unconstrained: f64,
    /// Share of the K places filled by grasps inside the cone when selecting within it from
    /// `draws` draws (best first); short answers count their missing places as outside.
    pub share_inside_constrained: f64,
    /// Share of frames whose draws had fewer than K inside the cone (a short answer).
    pub share_frames_short: f64,
    /// Draws decoded per frame for the constrained selection.
    pub draws: usize,
    /// Best-of-K MPJPE (mm) of the constrained selection, over frames with at least one grasp.
    pub constrained_mpjpe_mm_best_of_k: f64,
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
    /// The K samples of every frame against the frame's box.
    pub generated: QualityFigures,
    /// The ground-truth hands of the same frames against the same boxes.
    pub ground_truth: QualityFigures,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ranking: Option<RankingFigures>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub approach: Option<ApproachFigures>,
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
    /// Refinement steps applied to the samples (0: none).
    pub refine_steps: usize,
    /// Whether grasps were scored (the model has a quality calibration).
    pub calibrated: bool,
    /// The approach cone measured, if any: its unit direction and half-angle (degrees).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub approach_direction: Option<[f64; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub approach_max_angle_deg: Option<f64>,
    pub per_object: BTreeMap<String, Figures>,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error("{0}")]
    Split(String),
    #[error("the model records no split (an imported checkpoint?): use --split all")]
    NoSplit,
    #[error("the {0:?} part of the model's split has no frames in this data file (use --split all for a file the model never saw)")]
    EmptyPart(SplitPart),
    #[error("frame id {frame:?} of {sequence} is not a number")]
    FrameId { frame: String, sequence: String },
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
    generated: QualitySums,
    truth: QualitySums,
    ranking: Option<RankingSums>,
    approach: Option<ApproachSums>,
    /// Box-frame joints of every generated and ground-truth grasp, for the diversity.
    generated_rows: Vec<Vec<f64>>,
    truth_rows: Vec<Vec<f64>>,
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
        self.generated.add(&o.generated);
        self.truth.add(&o.truth);
        merge(&mut self.ranking, &o.ranking, RankingSums::add);
        merge(&mut self.approach, &o.approach, ApproachSums::add);
        self.generated_rows.extend(o.generated_rows.iter().cloned());
        self.truth_rows.extend(o.truth_rows.iter().cloned());
    }

    /// The dissertation's metric: one z ~ N(0, I) against the truth, standardised, in the model's frame.
    fn add_dissertation_metric(
        &mut self,
        model: &GraspModel,
        f: &EvalFrame,
        seed: u64,
        stamp: (i32, u32),
        scratch: &mut Scratch,
    ) {
        let (mut truth_std, _) =
            to_model_frame(model.config().features.frame, f.hand_cam, f.cond_cam);
        model.scalers().hand.standardise(&mut truth_std);
        for (p, t) in model
            .standard_draw_standardised(f.cond_cam, seed, stamp, scratch)
            .iter()
            .zip(&truth_std)
        {
            self.sq += ((p - t) as f64).powi(2);
            self.abs += (p - t).abs() as f64;
        }
        self.values += hand::DIM;
    }

    /// A frame's K grasps (sample 0 a plain prior draw) against its truth and its box, and the
    /// truth against the same box.
    fn add_grasps(
        &mut self,
        f: &EvalFrame,
        grasps: &[JudgedGrasp],
        calibration: Option<&QualityCalibration>,
        baseline: &[[f32; 3]; NUM_JOINTS],
    ) {
        let errors: Vec<f64> =
            grasps.iter().map(|g| mpjpe_mm(&g.hand.joints, f.hand_cam, false)).collect();
        self.k1 += errors[0];
        self.best += errors.iter().copied().fold(f64::INFINITY, f64::min);
        self.root_rel += mpjpe_mm(&grasps[0].hand.joints, f.hand_cam, true);
        self.pose_deg += local_pose_error_deg(&grasps[0].hand, f.hand_cam);
        self.mean_pose += mpjpe_mm(baseline, f.hand_cam, false);
        self.frames += 1;
        let truth = HandSample::from_vector(f.hand_cam);
        self.truth.add_grasp(&assess(
            &truth.joints,
            &OrientedBox::from_condition(f.cond_cam),
            calibration,
        ));
        self.truth_rows.push(box_frame_row(&truth.joints, f.cond_cam));
        for g in grasps {
            self.generated.add_grasp(&g.quality);
            self.generated_rows.push(box_frame_row(&g.hand.joints, f.cond_cam));
        }
        if let Some(scores) = quality_scores(grasps) {
            self.ranking
                .get_or_insert_with(RankingSums::default)
                .add_frame(&errors, grasps, &scores);
        }
    }

    fn figures(&self, seed: u64) -> Figures {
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
            generated: self.generated.figures(diversity(&self.generated_rows, seed)),
            ground_truth: self.truth.figures(diversity(&self.truth_rows, seed)),
            ranking: self.ranking.as_ref().map(RankingSums::figures),
            approach: self.approach.as_ref().map(ApproachSums::figures),
        }
    }
}

fn merge<T: Clone>(into: &mut Option<T>, from: &Option<T>, add: fn(&mut T, &T)) {
    match (into.as_mut(), from) {
        (Some(a), Some(b)) => add(a, b),
        (None, Some(b)) => *into = Some(b.clone()),
        _ => {}
    }
}

#[derive(Default, Clone)]
struct QualitySums {
    grasps: usize,
    penetration_mm: f64,
    over_5mm: usize,
    contacts: usize,
    two_with_thumb: usize,
    opposed: usize,
    anatomical: usize,
    judged: usize,
}

/// Penetration beyond which a grasp counts as deep (mm), as the field reports it.
const DEEP_MM: f64 = 5.0;

impl QualitySums {
    fn add_grasp(&mut self, q: &GraspQuality) {
        let mm = 1000.0 * q.penetration_depth_m;
        self.grasps += 1;
        self.penetration_mm += mm;
        self.over_5mm += (mm > DEEP_MM) as usize;
        self.contacts += q.contacts();
        self.two_with_thumb += q.two_finger_contact() as usize;
        self.opposed += q.thumb_opposed as usize;
        if let Some(a) = q.anatomical {
            self.judged += 1;
            self.anatomical += a as usize;
        }
    }

    fn add(&mut self, o: &QualitySums) {
        self.grasps += o.grasps;
        self.penetration_mm += o.penetration_mm;
        self.over_5mm += o.over_5mm;
        self.contacts += o.contacts;
        self.two_with_thumb += o.two_with_thumb;
        self.opposed += o.opposed;
        self.anatomical += o.anatomical;
        self.judged += o.judged;
    }

    fn figures(&self, d: Diversity) -> QualityFigures {
        let n = self.grasps.max(1) as f64;
        QualityFigures {
            grasps: self.grasps,
            penetration_mm_mean: self.penetration_mm / n,
            penetration_share_over_5mm: self.over_5mm as f64 / n,
            contact_fingertips_mean: self.contacts as f64 / n,
            contact_share_two_with_thumb: self.two_with_thumb as f64 / n,
            thumb_opposed_share: self.opposed as f64 / n,
            anatomical_share: (self.judged > 0)
                .then(|| self.anatomical as f64 / self.judged as f64),
            diversity_entropy: d.entropy,
            diversity_cluster_size_mm: 1000.0 * d.cluster_size,
        }
    }
}

/// Per-frame sums of the top-ranked grasp's figures and of the mean over the K.
#[derive(Default, Clone)]
struct RankingSums {
    frames: usize,
    top: [f64; 5],
    random: [f64; 5],
    top4_two: f64,
}

impl RankingSums {
    /// Figures of one grasp: MPJPE, contacts, two-finger contact, deep penetration, score.
    fn of(error: f64, g: &JudgedGrasp) -> [f64; 5] {
        let q = &g.quality;
        [
            error,
            q.contacts() as f64,
            q.two_finger_contact() as u8 as f64,
            (1000.0 * q.penetration_depth_m > DEEP_MM) as u8 as f64,
            g.score.unwrap_or(0.0),
        ]
    }

    fn add_frame(&mut self, errors: &[f64], grasps: &[JudgedGrasp], scores: &[f64]) {
        let order = best_first(scores);
        let k = grasps.len() as f64;
        let each: Vec<[f64; 5]> = errors.iter().zip(grasps).map(|(&e, g)| Self::of(e, g)).collect();
        self.frames += 1;
        (0..5).for_each(|i| {
            self.top[i] += each[order[0]][i];
            self.random[i] += each.iter().map(|v| v[i]).sum::<f64>() / k;
        });
        let top4 = &order[..order.len().min(4)];
        self.top4_two += top4.iter().map(|&i| each[i][2]).sum::<f64>() / top4.len() as f64;
    }

    fn add(&mut self, o: &RankingSums) {
        self.frames += o.frames;
        (0..5).for_each(|i| {
            self.top[i] += o.top[i];
            self.random[i] += o.random[i];
        });
        self.top4_two += o.top4_two;
    }

    fn figures(&self) -> RankingFigures {
        let f = self.frames.max(1) as f64;
        let (t, r) = (self.top.map(|v| v / f), self.random.map(|v| v / f));
        RankingFigures {
            top_mpjpe_mm: t[0],
            random_mpjpe_mm: r[0],
            top_contact_fingertips_mean: t[1],
            random_contact_fingertips_mean: r[1],
            top_share_two_with_thumb: t[2],
            random_share_two_with_thumb: r[2],
            top_penetration_share_over_5mm: t[3],
            random_penetration_share_over_5mm: r[3],
            top4_share_two_with_thumb: self.top4_two / f,
            top_score_mean: t[4],
            random_score_mean: r[4],
        }
    }
}

#[derive(Default, Clone)]
struct ApproachSums {
    frames: usize,
    unconstrained: f64,
    constrained: f64,
    short: usize,
    draws: usize,
    best: f64,
    best_frames: usize,
}

impl ApproachSums {
    fn add(&mut self, o: &ApproachSums) {
        self.frames += o.frames;
        self.unconstrained += o.unconstrained;
        self.constrained += o.constrained;
        self.short += o.short;
        self.draws = self.draws.max(o.draws);
        self.best += o.best;
        self.best_frames += o.best_frames;
    }

    fn figures(&self) -> ApproachFigures {
        let f = self.frames.max(1) as f64;
        ApproachFigures {
            share_inside_unconstrained: self.unconstrained / f,
            share_inside_constrained: self.constrained / f,
            share_frames_short: self.short as f64 / f,
            draws: self.draws,
            constrained_mpjpe_mm_best_of_k: self.best / self.best_frames.max(1) as f64,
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
                let (pr, tr) = if root_relative {
                    (p[k] as f64 - pred[0][k] as f64, t(j, k) - t(0, k))
                } else {
                    (p[k] as f64, t(j, k))
                };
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

/// The joints of a hand in the box frame of its condition, as one row (for the diversity).
fn box_frame_row(joints: &[[f32; 3]; NUM_JOINTS], cond_cam: &[f32]) -> Vec<f64> {
    let b = OrientedBox::from_condition(cond_cam);
    joints
        .iter()
        .flat_map(|p| {
            let l = b.to_local(&to_vec3(*p));
            [l.x, l.y, l.z]
        })
        .collect()
}

/// Scores the `k` samples per frame the node publishes for it: representatives of `k * oversample`
/// prior draws (see [`GraspModel::sample`]), with the latents the node draws for the frame's video
/// stamp (sequence ordinal in name order among the evaluated frames, 30 fps) and the node's seed,
/// refined and judged as [`crate::quality::judge`] does. The one-sample figures are those of
/// sample 0, a plain prior draw. Every grasp figure is also given for the frames' ground-truth
/// hands; the ranking figures need a calibration.
pub fn evaluate(
    model: &GraspModel,
    calibration: Option<&QualityCalibration>,
    frames: &[EvalFrame],
    opts: &EvalOptions,
    baseline: &[[f32; 3]; NUM_JOINTS],
) -> EvalReport {
    let k = opts.k.max(1);
    let ordinals: BTreeMap<&str, usize> = {
        let mut names: Vec<&str> = frames.iter().map(|f| f.sequence).collect();
        names.sort_unstable();
        names.dedup();
        names.into_iter().enumerate().map(|(i, s)| (s, i)).collect()
    };
    let mut scratch = Scratch::default();
    let mut per_object: BTreeMap<String, Sums> = BTreeMap::new();
    for f in frames {
        let stamp = video_stamp(ordinals[f.sequence], f.frame_number);
        let drawn = model.sample(f.cond_cam, opts.seed, stamp, k, opts.oversample, &mut scratch);
        let grasps = judge(drawn, f.cond_cam, calibration, opts.refine_steps);
        let s = per_object.entry(f.object.to_string()).or_default();
        s.add_dissertation_metric(model, f, opts.seed, stamp, &mut scratch);
        s.add_grasps(f, &grasps, calibration, baseline);
        if let Some(cone) = &opts.approach {
            let a = s.approach.get_or_insert_with(ApproachSums::default);
            measure_cone(a, model, calibration, f, stamp, cone, &grasps, opts, &mut scratch);
        }
    }
    let mut all = Sums::default();
    per_object.values().for_each(|s| all.add(s));
    debug_assert!(frames.iter().all(|f| f.cond_cam.len() == condition::DIM));
    EvalReport {
        all: all.figures(opts.seed),
        k,
        oversample: effective_oversample(k, opts.oversample),
        seed: opts.seed,
        latents: model.latent_source(),
        part: String::new(),
        mean_pose_from: String::new(),
        refine_steps: opts.refine_steps,
        calibrated: calibration.is_some(),
        approach_direction: opts.approach.map(|c| c.direction.into_inner().into()),
        approach_max_angle_deg: opts.approach.map(|c| c.max_angle_deg),
        per_object: per_object.into_iter().map(|(o, s)| (o, s.figures(opts.seed))).collect(),
    }
}

/// One frame's cone figures: the published K as drawn, and a selection within the cone from
/// `k * approach_oversample` draws of the frame's latents (refined and judged alike).
#[allow(clippy::too_many_arguments)]
fn measure_cone(
    a: &mut ApproachSums,
    model: &GraspModel,
    calibration: Option<&QualityCalibration>,
    f: &EvalFrame,
    stamp: (i32, u32),
    cone: &ApproachCone,
    published: &[JudgedGrasp],
    opts: &EvalOptions,
    scratch: &mut Scratch,
) {
    let k = published.len();
    let draws = k * opts.approach_oversample.max(1);
    let latents = model.latents(opts.seed, stamp, draws);
    let decoded =
        model.decode_standardised(&model.standardised_condition(f.cond_cam), &latents, scratch);
    let judged = judge(
        model.hands_in_camera_frame(f.cond_cam, decoded),
        f.cond_cam,
        calibration,
        opts.refine_steps,
    );
    let joints: Vec<[[f32; 3]; NUM_JOINTS]> = judged.iter().map(|g| g.hand.joints).collect();
    let selection = select_in_cone(&joints, quality_scores(&judged).as_deref(), cone, k);
    a.frames += 1;
    a.draws = draws;
    a.unconstrained +=
        published.iter().filter(|g| cone.contains(&g.hand.joints)).count() as f64 / k as f64;
    a.constrained += selection.chosen.len() as f64 / k as f64;
    a.short += (selection.chosen.len() < k) as usize;
    if let Some(best) = selection
        .chosen
        .iter()
        .map(|&i| mpjpe_mm(&joints[i], f.hand_cam, false))
        .min_by(f64::total_cmp)
    {
        a.best += best;
        a.best_frames += 1;
    }
}

/// Evaluates a model on one part of the split recorded in it, rebuilt on a prepared set.
pub fn evaluate_part(
    model: &GraspModel,
    calibration: Option<&QualityCalibration>,
    set: &PreparedSet,
    part: SplitPart,
    opts: &EvalOptions,
) -> Result<EvalReport, EvalError> {
    let sequences: Vec<&str> = set.frames.iter().map(|f| f.sequence.as_str()).collect();
    let recorded = model.config().provenance.split.as_ref().map(|r| rebuild(r, &sequences));
    let split = match (recorded, part) {
        (Some(Ok(split)), _) => split,
        // every frame, of a file the split does not fit: no training part to take a baseline from
        (_, SplitPart::All) => Split::default(),
        (Some(Err(e)), _) => return Err(EvalError::Split(e.to_string())),
        (None, _) => return Err(EvalError::NoSplit),
    };
    let rows = split.part(part, set.len());
    if rows.is_empty() {
        return Err(EvalError::EmptyPart(part));
    }
    let hands = set.hand_matrix();
    let conds = set.condition_matrix();
    let (baseline_rows, mean_pose_from) = if split.train.is_empty() {
        (&rows, "evaluated frames")
    } else {
        (&split.train, "train part")
    };
    let baseline = mean_joints(
        &baseline_rows
            .iter()
            .flat_map(|&r| &hands[r * hand::DIM..(r + 1) * hand::DIM])
            .copied()
            .collect::<Vec<f32>>(),
    );
    let frames = rows
        .iter()
        .map(|&r| {
            let f = &set.frames[r];
            let frame_number = f.frame.parse::<u32>().map_err(|_| EvalError::FrameId {
                frame: f.frame.clone(),
                sequence: f.sequence.clone(),
            })?;
            Ok(EvalFrame {
                hand_cam: &hands[r * hand::DIM..(r + 1) * hand::DIM],
                cond_cam: &conds[r * condition::DIM..(r + 1) * condition::DIM],
                sequence: &f.sequence,
                object: &f.object,
                frame_number,
            })
        })
        .collect::<Result<Vec<_>, EvalError>>()?;
    let mut report = evaluate(model, calibration, &frames, opts, &baseline);
    report.part = format!("{part:?}").to_lowercase();
    report.mean_pose_from = mean_pose_from.into();
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{from_vec3, rotation_to_axis_angle, RigidTransform};
    use crate::model_dir::quality_calibration::FittedOn;
    use crate::quality::calibration::{fit, TrainingGrasp};

    /// Frames of one box with a hand resting on its +y face (a random model's hands mean nothing,
    /// but every figure is defined for them).
    fn frames_on_a_box() -> (Vec<Vec<f32>>, Vec<f32>) {
        let b = OrientedBox {
            frame: RigidTransform::from_axis_angle([0.1, 0.4, -0.3], [0.0, 0.02, -0.5]),
            half_extents: [0.09, 0.05, 0.07],
        };
        let mut cond = from_vec3(b.frame.translation).to_vec();
        cond.extend(rotation_to_axis_angle(&b.frame.rotation));
        b.corners().iter().for_each(|k| cond.extend(k));
        let hands = (0..6)
            .map(|i| {
                let mut h = vec![0.0f32; hand::DIM];
                for j in 0..NUM_JOINTS {
                    let local = nalgebra::Vector3::new(
                        0.06 - 0.006 * j as f64,
                        0.06 + 0.0005 * i as f64,
                        0.003 * (j % 5) as f64,
                    );
                    h[hand::JOINTS.start + 3 * j..][..3].copy_from_slice(&from_vec3(
                        b.frame.rotation * local + b.frame.translation,
                    ));
                }
                h
            })
            .collect();
        (hands, cond)
    }

    #[test]
    fn eval_reports_the_grasp_figures_for_samples_and_truth_and_ranks_only_with_a_calibration() {
        let model = GraspModel::synthetic(2).unwrap();
        let (hands, cond) = frames_on_a_box();
        let frames: Vec<EvalFrame> = hands
            .iter()
            .enumerate()
            .map(|(i, h)| EvalFrame {
                hand_cam: h,
                cond_cam: &cond,
                sequence: "S1",
                object: "box",
                frame_number: i as u32,
            })
            .collect();
        let baseline = mean_joints(&hands.concat());
        let training = hands.iter().map(|h| TrainingGrasp {
            joints: HandSample::from_vector(h).joints,
            cond_cam: &cond,
            object: "box",
        });
        let fitted_on = FittedOn {
            data_file: "hand-made".into(),
            data_sha256: String::new(),
            train_frames: hands.len(),
            validation_frames: 0,
        };
        let calibration = fit(training, std::iter::empty(), fitted_on).unwrap();
        let cone = ApproachCone::new([0.0, 0.0, -1.0], 90.0).unwrap();
        let opts =
            EvalOptions { approach: cone, approach_oversample: 2, ..EvalOptions::new(4, 2, 0) };
        let with = evaluate(&model, Some(&calibration), &frames, &opts, &baseline);
        assert!(with.calibrated);
        assert_eq!((with.all.generated.grasps, with.all.ground_truth.grasps), (24, 6));
        // the truth is its own calibration: anatomical, and measured as the hands were placed
        assert_eq!(with.all.ground_truth.anatomical_share, Some(1.0));
        let ranking = with.all.ranking.as_ref().expect("a calibrated model's grasps are ranked");
        assert!(ranking.top_score_mean >= ranking.random_score_mean);
        let approach = with.all.approach.as_ref().expect("a cone was given");
        assert_eq!(approach.draws, 8);
        assert!(
            (0.0..=1.0).contains(&approach.share_inside_unconstrained)
                && approach.share_inside_constrained >= 0.0
        );
        assert_eq!(
            with.per_object["box"].generated, with.all.generated,
            "one object: its figures are all the figures"
        );
        // the same again, exactly; without a calibration, no ranking and no anatomical judgement
        assert_eq!(evaluate(&model, Some(&calibration), &frames, &opts, &baseline).all, with.all);
        let without = evaluate(&model, None, &frames, &EvalOptions::new(4, 2, 0), &baseline);
        assert!(
            !without.calibrated && without.all.ranking.is_none() && without.all.approach.is_none()
        );
        assert_eq!(without.all.generated.anatomical_share, None);
        assert_eq!(
            without.all.generated.penetration_mm_mean, with.all.generated.penetration_mm_mean,
            "the geometry needs no calibration"
        );
        assert_eq!(without.all.mpjpe_mm_best_of_k, with.all.mpjpe_mm_best_of_k);
    }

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
