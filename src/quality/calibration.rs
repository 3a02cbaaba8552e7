//! The score of a grasp, calibrated on the training hands, and the fitting of that calibration
//! (`model_dir::quality_calibration`, the file's format and checks).
//!
//! **Fitting.** Every training hand is measured against its own frame's box ([`super::assess`]).
//! Over all of them: the range of each bone length and flexion angle (the anatomical check, with
//! margins that let every validation hand pass: [`fit`]). Per
//! training object: its median box (half extents sorted largest first), the distribution of its
//! grasps' deepest penetration (as [`QUANTILES`] + 1 order statistics), how many of its grasps have
//! 0 to 5 fingertips in contact, how many have the thumb opposed, and the distribution of their
//! typicality (below).
//!
//! **Typicality against one object's grasps** (each term a mid-p-value, ties counted half, so a
//! grasp just like every reference one gets one half):
//! - penetration: the share of the object's grasps that penetrate deeper than this one;
//! - contact: the share with fewer fingertips in contact;
//! - opposition: the share with it less (opposed beats not opposed);
//!
//! and the typicality is their product. **Score**: the share of the object's own grasps less
//! typical than this one (again ties counted half), so that scores of training grasps are spread
//! evenly over [0, 1], and a score of 0.3 says that 30 % of real grasps of such boxes look less
//! typical. A grasp of a box is compared with every training object, each weighing
//! exp(-d / size_similarity), d the sum over the three sorted axes of |ln(half extent / the
//! object's)|: the score is the weighted mean of its scores against each object. A hand outside the
//! anatomical ranges is less typical than every training hand: it scores 0.

use std::collections::BTreeMap;

use crate::data::split::Split;
use crate::geometry::OrientedBox;
use crate::layout::{condition, hand, NUM_JOINTS};
use crate::model_dir::quality_calibration::{
    FittedOn, Interval, ObjectReference, QualityCalibration, CALIBRATED_BONES, CALIBRATED_FLEXIONS,
    CONTACT_COUNTS, QUALITY_CALIBRATION_FORMAT,
};

use super::hand_shape::{bone_lengths, flexion_angles, joint_vectors, NUM_BONES, NUM_FLEXIONS};
use super::{assess, GraspQuality, QualityError};
use crate::sampler::HandSample;

const _: () = assert!(NUM_BONES == CALIBRATED_BONES && NUM_FLEXIONS == CALIBRATED_FLEXIONS);

/// Distributions are kept as this many + 1 order statistics.
pub const QUANTILES: usize = 100;
/// The least margins the anatomical check allows beyond the training hands' ranges (the
/// validation hands may widen them: [`fit`]).
pub const MIN_BONE_LENGTH_MARGIN_M: f64 = 0.002;
pub const MIN_FLEXION_MARGIN_DEG: f64 = 5.0;
/// Width of the size similarity, in summed |ln| of half-extent ratios: a box twice as long on one
/// axis (d = 0.69) weighs 0.06 of an identical one.
pub const SIZE_SIMILARITY: f64 = 0.25;

/// One training hand and the raw camera-frame condition of its frame.
pub struct TrainingGrasp<'a> {
    pub joints: [[f32; 3]; NUM_JOINTS],
    pub cond_cam: &'a [f32],
    pub object: &'a str,
}

/// What fitting measures of one training grasp.
struct Measured {
    quality: GraspQuality,
    half_extents: [f64; 3],
}

/// Fits a calibration on the training grasps. The anatomical margins are the largest excess of any
/// `validation` hand (held-out sequences of the same data) beyond the training ranges, at least
/// [`MIN_BONE_LENGTH_MARGIN_M`] and [`MIN_FLEXION_MARGIN_DEG`]: every validation hand then passes,
/// so a new subject's real grasps are not judged implausible because the training subjects never
/// curled a finger quite so far.
pub fn fit<'a>(
    grasps: impl IntoIterator<Item = TrainingGrasp<'a>>,
    validation: impl IntoIterator<Item = [[f32; 3]; NUM_JOINTS]>,
    fitted_on: FittedOn,
) -> Result<QualityCalibration, QualityError> {
    let mut bone_length_m =
        vec![Interval { min: f64::INFINITY, max: f64::NEG_INFINITY }; NUM_BONES];
    let mut flexion_deg =
        vec![Interval { min: f64::INFINITY, max: f64::NEG_INFINITY }; NUM_FLEXIONS];
    let mut by_object: BTreeMap<&str, Vec<Measured>> = BTreeMap::new();
    for g in grasps {
        let b = OrientedBox::from_condition(g.cond_cam);
        let joints = joint_vectors(&g.joints);
        widen(&mut bone_length_m, &bone_lengths(&joints));
        widen(&mut flexion_deg, &flexion_angles(&joints));
        by_object.entry(g.object).or_default().push(Measured {
            quality: assess(&g.joints, &b, None),
            half_extents: sorted_half_extents(&b),
        });
    }
    if by_object.is_empty() {
        return Err(QualityError::BadParameter {
            name: "training grasps",
            value: "none".into(),
            expected: "a calibration needs at least one",
        });
    }
    let (mut bone_length_margin_m, mut flexion_margin_deg) =
        (MIN_BONE_LENGTH_MARGIN_M, MIN_FLEXION_MARGIN_DEG);
    for joints in validation {
        let joints = joint_vectors(&joints);
        bone_length_margin_m =
            bone_length_margin_m.max(excess(&bone_length_m, &bone_lengths(&joints)));
        flexion_margin_deg = flexion_margin_deg.max(excess(&flexion_deg, &flexion_angles(&joints)));
    }
    let objects =
        by_object.into_iter().map(|(object, grasps)| object_reference(object, &grasps)).collect();
    Ok(QualityCalibration {
        format: QUALITY_CALIBRATION_FORMAT.into(),
        fitted_on,
        bone_length_m,
        flexion_deg,
        bone_length_margin_m,
        flexion_margin_deg,
        size_similarity: SIZE_SIMILARITY,
        objects,
    })
}

/// How far the farthest value lies outside its range (0 when all are inside).
fn excess(ranges: &[Interval], values: &[f64]) -> f64 {
    ranges.iter().zip(values).map(|(r, &v)| (r.min - v).max(v - r.max)).fold(0.0, f64::max)
}

/// Fits a calibration on rows of raw camera-frame hand (114) and condition (30) matrices: the
/// training part of a split (with the object of every row) and its validation part ([`fit`]).
pub fn fit_on_rows(
    hands_cam: &[f32],
    conds_cam: &[f32],
    objects: &[&str],
    split: &Split,
    fitted_on: FittedOn,
) -> Result<QualityCalibration, QualityError> {
    let joints =
        |r: usize| HandSample::from_vector(&hands_cam[r * hand::DIM..(r + 1) * hand::DIM]).joints;
    let grasps = split.train.iter().map(|&r| TrainingGrasp {
        joints: joints(r),
        cond_cam: &conds_cam[r * condition::DIM..(r + 1) * condition::DIM],
        object: objects[r],
    });
    fit(grasps, split.val.iter().map(|&r| joints(r)), fitted_on)
}

fn widen(ranges: &mut [Interval], values: &[f64]) {
    for (r, &v) in ranges.iter_mut().zip(values) {
        r.min = r.min.min(v);
        r.max = r.max.max(v);
    }
}

fn sorted_half_extents(b: &OrientedBox) -> [f64; 3] {
    let mut h = b.half_extents;
    h.sort_by(|a, b| b.total_cmp(a));
    h
}

fn object_reference(object: &str, grasps: &[Measured]) -> ObjectReference {
    let half_extents_m =
        std::array::from_fn(|i| median(grasps.iter().map(|g| g.half_extents[i]).collect()));
    let mut contact_count_frames = [0; CONTACT_COUNTS];
    grasps.iter().for_each(|g| contact_count_frames[g.quality.contacts()] += 1);
    let mut reference = ObjectReference {
        object: object.to_string(),
        frames: grasps.len(),
        half_extents_m,
        penetration_mm_quantiles: quantiles(
            grasps.iter().map(|g| 1000.0 * g.quality.penetration_depth_m).collect(),
        ),
        contact_count_frames,
        thumb_opposed_frames: grasps.iter().filter(|g| g.quality.thumb_opposed).count(),
        typicality_quantiles: Vec::new(),
    };
    reference.typicality_quantiles =
        quantiles(grasps.iter().map(|g| typicality(&reference, &g.quality)).collect());
    reference
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// [`QUANTILES`] + 1 evenly spaced order statistics of `v` (not empty), minimum first.
fn quantiles(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    let last = (v.len() - 1) as f64;
    (0..=QUANTILES).map(|i| v[(i as f64 * last / QUANTILES as f64).round() as usize]).collect()
}

/// The mid-distribution function of a distribution given by order statistics `q`: the share below
/// `x` plus half the share equal to it, read off the piecewise-linear quantile function.
pub fn mid_cdf(q: &[f64], x: f64) -> f64 {
    let n = q.len() - 1;
    if x < q[0] {
        return 0.0;
    }
    if x > q[n] {
        return 1.0;
    }
    let position = |i: usize| {
        if q[i] == x {
            i as f64
        } else {
            (i - 1) as f64 + (x - q[i - 1]) / (q[i] - q[i - 1])
        }
    };
    // the first order statistic at or above x, and the last at or below it
    let first = q.partition_point(|v| *v < x);
    let last = q.partition_point(|v| *v <= x) - 1;
    let below = position(first);
    let above = if q[last] == x { last as f64 } else { position(last + 1) };
    (below + above) / (2.0 * n as f64)
}

/// A grasp's typicality against one object's grasps (the module comment).
fn typicality(o: &ObjectReference, q: &GraspQuality) -> f64 {
    let frames = o.frames as f64;
    let penetration = 1.0 - mid_cdf(&o.penetration_mm_quantiles, 1000.0 * q.penetration_depth_m);
    let c = q.contacts();
    let contact = (o.contact_count_frames[..c].iter().sum::<usize>() as f64
        + 0.5 * o.contact_count_frames[c] as f64)
        / frames;
    let opposed = o.thumb_opposed_frames as f64;
    let opposition = match q.thumb_opposed {
        true => (frames - opposed + 0.5 * opposed) / frames,
        false => 0.5 * (frames - opposed) / frames,
    };
    penetration * contact * opposition
}

/// Scores grasps of one box: the weights of the training objects are worked out once.
pub struct Scorer<'a> {
    calibration: &'a QualityCalibration,
    weights: Vec<f64>,
}

impl<'a> Scorer<'a> {
    pub fn new(calibration: &'a QualityCalibration, b: &OrientedBox) -> Scorer<'a> {
        let h = sorted_half_extents(b);
        let d: Vec<f64> = calibration
            .objects
            .iter()
            .map(|o| (0..3).map(|i| (h[i] / o.half_extents_m[i]).ln().abs()).sum())
            .collect();
        let nearest = d.iter().copied().fold(f64::INFINITY, f64::min);
        // relative to the nearest object, so that a box unlike all of them still weighs them
        let raw: Vec<f64> =
            d.iter().map(|d| (-(d - nearest) / calibration.size_similarity).exp()).collect();
        let total: f64 = raw.iter().sum();
        Scorer { calibration, weights: raw.into_iter().map(|w| w / total).collect() }
    }

    /// The score in [0, 1] of a grasp of this box (the module comment). `q` must have been
    /// assessed with this calibration: a hand judged not anatomical (or not judged) scores 0.
    pub fn score(&self, q: &GraspQuality) -> f64 {
        if q.anatomical != Some(true) {
            return 0.0;
        }
        let objects = &self.calibration.objects;
        objects
            .iter()
            .zip(&self.weights)
            .map(|(o, w)| w * mid_cdf(&o.typicality_quantiles, typicality(o, q)))
            .sum::<f64>()
            .clamp(0.0, 1.0)
    }

    /// The penetration depth (m) that a share `p` of the training grasps of such boxes stay within
    /// (weighted over the objects as the score weighs them).
    pub fn typical_penetration_m(&self, p: f64) -> f64 {
        let index = |q: &[f64]| q[((q.len() - 1) as f64 * p.clamp(0.0, 1.0)).round() as usize];
        self.calibration
            .objects
            .iter()
            .zip(&self.weights)
            .map(|(o, w)| w * index(&o.penetration_mm_quantiles))
            .sum::<f64>()
            / 1000.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{from_vec3, rotation_to_axis_angle, RigidTransform};
    use crate::quality::hand_shape::{tests::flat_hand, DISTAL_RADIUS};
    use nalgebra::Vector3;

    /// The raw condition of a box: its pose and its corners.
    fn condition_of(b: &OrientedBox) -> Vec<f32> {
        let mut c = from_vec3(b.frame.translation).to_vec();
        c.extend(rotation_to_axis_angle(&b.frame.rotation));
        b.corners().iter().for_each(|k| c.extend(k));
        c
    }

    /// A flat hand on the box's +y face, its joint centres `lift` metres above the fingertips'
    /// touching height, shifted by `slide` along x.
    fn hand_on(b: &OrientedBox, lift: f64, slide: f64) -> [[f32; 3]; NUM_JOINTS] {
        let y = b.half_extents[1] + DISTAL_RADIUS + lift;
        flat_hand(0.0).map(|p| {
            from_vec3(b.frame.rotation * Vector3::new(p.x + slide, y, p.z) + b.frame.translation)
        })
    }

    #[test]
    fn a_hand_sunk_into_the_box_scores_worse_than_the_same_hand_on_it() {
        let b = OrientedBox {
            frame: RigidTransform::from_axis_angle([0.2, -0.6, 0.4], [0.05, 0.0, -0.5]),
            half_extents: [0.09, 0.05, 0.07],
        };
        let cond = condition_of(&b);
        // training grasps: the hand resting on the face, a millimetre or two either way
        let training: Vec<[[f32; 3]; NUM_JOINTS]> = (0..40)
            .map(|i| hand_on(&b, 0.0005 * ((i % 9) as f64 - 4.0), 0.001 * (i % 5) as f64))
            .collect();
        let fitted_on = FittedOn {
            data_file: "hand-made".into(),
            data_sha256: String::new(),
            train_frames: training.len(),
            validation_frames: 0,
        };
        let grasps =
            training.iter().map(|&joints| TrainingGrasp { joints, cond_cam: &cond, object: "box" });
        let c = fit(grasps, std::iter::empty(), fitted_on).unwrap();
        c.check().unwrap();
        let scorer = Scorer::new(&c, &b);
        let score = |joints: [[f32; 3]; NUM_JOINTS]| scorer.score(&assess(&joints, &b, Some(&c)));
        let on = score(hand_on(&b, 0.0, 0.002));
        let sunk = score(hand_on(&b, -0.02, 0.002));
        let floating = score(hand_on(&b, 0.04, 0.002));
        assert!(on > 0.3, "a hand like the training ones: {on}");
        assert!(sunk < on && floating < on, "sunk {sunk}, floating {floating}, on the face {on}");
        assert!(sunk < 0.05, "deeper than every training grasp: {sunk}");
        // a hand of other proportions is not anatomical, and scores 0
        let mut stretched = hand_on(&b, 0.0, 0.002);
        stretched[17] = from_vec3(
            crate::geometry::to_vec3(stretched[17])
                + b.frame.rotation * Vector3::new(-0.03, 0.0, 0.0),
        );
        assert_eq!(assess(&stretched, &b, Some(&c)).anatomical, Some(false));
        assert_eq!(score(stretched), 0.0);
        // the box's size picks the reference: one object here, so any box weighs it fully
        assert!(
            (Scorer::new(&c, &OrientedBox { half_extents: [0.2, 0.01, 0.01], ..b }).weights[0]
                - 1.0)
                .abs()
                < 1e-12
        );
    }

    #[test]
    fn the_mid_distribution_function_counts_ties_half() {
        let q = [0.0, 0.0, 0.0, 1.0, 2.0];
        assert_eq!(mid_cdf(&q, -1.0), 0.0);
        assert_eq!(mid_cdf(&q, 3.0), 1.0);
        // three of five order statistics at 0: positions 0..2 of 4, the middle one
        assert!((mid_cdf(&q, 0.0) - 1.0 / 4.0).abs() < 1e-12);
        assert!((mid_cdf(&q, 1.5) - 3.5 / 4.0).abs() < 1e-12);
        assert!((mid_cdf(&q, 2.0) - 1.0).abs() < 1e-12);
        let even = quantiles((0..=1000).map(|v| v as f64).collect());
        assert!((mid_cdf(&even, 250.0) - 0.25).abs() < 1e-9);
    }
}
