//! How good a generated grasp looks against the object's oriented bounding box, with nothing but a
//! box and 21 joints: the figures the grasp-synthesis literature reports (GrabNet, GraspTTA), a
//! score calibrated on the training hands, ranking, an approach constraint and a small rigid
//! refinement. Pure math: no ROS, no files.
//!
//! - [`hand_shape`]: the hand as 21 joint spheres and 20 bone capsules (radii from hand surveys),
//!   bone lengths and flexion angles;
//! - [`box_contact`]: exact penetration depth, fingertip contact (GraspTTA's 5 mm), thumb opposition;
//! - [`calibration`]: fitting `quality_calibration.json` on the training hands, and the score;
//! - [`ranking`]: best first, `min_score`, the approach cone;
//! - [`refine`]: a few descent steps on a small rigid correction of each grasp;
//! - [`diversity`]: k-means diversity (20 clusters), as GraspTTA's evaluation measures it.
//!
//! A bounding box is not the object's surface: fingers round a banana or a mustard bottle lie inside
//! its box. So no figure is judged against zero: the score compares a grasp with the training
//! grasps of boxes of that size, and `eval` reports every figure for the ground-truth hands too.
//!
//! Without a calibration (an imported `.pth` checkpoint, a synthetic test model, an older model
//! directory without `quality_calibration.json`) the geometry is still measured, since it needs none, but
//! [`GraspQuality::anatomical`] is `None` (there are no training ranges to judge by), grasps get no
//! score (`None`, never a made-up number), ranking keeps the draw order and a positive
//! `min_score` is refused ([`QualityError::NoCalibration`]).

pub mod box_contact;
pub mod calibration;
pub mod diversity;
pub mod hand_shape;
pub mod ranking;
pub mod refine;

use crate::geometry::OrientedBox;
use crate::layout::NUM_JOINTS;
use crate::model_dir::quality_calibration::QualityCalibration;
use crate::sampler::HandSample;

use box_contact::HandInBox;
use hand_shape::{bone_lengths, flexion_angles, joint_vectors};

/// What is measured of one hand against one box. Field meanings are those of the message
/// `grasp_pose_msgs/GraspQuality`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct GraspQuality {
    /// Deepest penetration of any joint sphere or bone capsule into the box (m; 0: none).
    pub penetration_depth_m: f64,
    /// Fingertips whose sphere's surface lies within 5 mm of the box's surface, in the order
    /// thumb, index, middle, ring, little.
    pub fingertip_contact: [bool; 5],
    /// The thumb tip and at least one other fingertip touch the box on opposite sides of it (the
    /// box's outward normals at the two tips point apart).
    pub thumb_opposed: bool,
    /// Every bone length and flexion angle lies within the range of the training hands (with the
    /// calibration's margins); `None` without a calibration.
    pub anatomical: Option<bool>,
}

impl GraspQuality {
    /// Fingertips in contact.
    pub fn contacts(&self) -> usize {
        self.fingertip_contact.iter().filter(|&&c| c).count()
    }

    /// At least two fingertips in contact, one of them the thumb: the field's "two-finger contact".
    pub fn two_finger_contact(&self) -> bool {
        self.fingertip_contact[0] && self.contacts() >= 2
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum QualityError {
    #[error("min_score is {0}, but the model has no quality calibration (quality_calibration.json), so its grasps carry no score: run `grasp_pose_gen calibrate`, or use min_score 0")]
    NoCalibration(f64),
    #[error("{name} is {value}: {expected}")]
    BadParameter { name: &'static str, value: String, expected: &'static str },
}

/// Measures one hand (joints in the frame of `b`) against the box.
pub fn assess(
    joints: &[[f32; 3]; NUM_JOINTS],
    b: &OrientedBox,
    calibration: Option<&QualityCalibration>,
) -> GraspQuality {
    let joints = joint_vectors(joints);
    let in_box = HandInBox::new(&joints, b);
    let fingertip_contact = in_box.fingertip_contact();
    GraspQuality {
        penetration_depth_m: in_box.deepest_penetration(),
        fingertip_contact,
        thumb_opposed: in_box.thumb_opposed(&fingertip_contact),
        anatomical: calibration.map(|c| is_anatomical(&joints, c)),
    }
}

/// Whether every bone length and flexion angle lies within the calibration's training ranges,
/// widened by its margins.
pub fn is_anatomical(
    joints: &[nalgebra::Vector3<f64>; NUM_JOINTS],
    c: &QualityCalibration,
) -> bool {
    let within = |v: f64, r: &crate::model_dir::quality_calibration::Interval, margin: f64| {
        v >= r.min - margin && v <= r.max + margin
    };
    let lengths_ok = bone_lengths(joints)
        .iter()
        .zip(&c.bone_length_m)
        .all(|(&l, r)| within(l, r, c.bone_length_margin_m));
    lengths_ok
        && flexion_angles(joints)
            .iter()
            .zip(&c.flexion_deg)
            .all(|(&a, r)| within(a, r, c.flexion_margin_deg))
}

/// One grasp as a request publishes it: the hand (refined, when asked), what was measured of it
/// and its score (`None` without a calibration).
#[derive(Debug, Clone, PartialEq)]
pub struct JudgedGrasp {
    pub hand: HandSample,
    pub quality: GraspQuality,
    pub score: Option<f64>,
}

/// The path every grasp of a request takes after decoding: `refine_steps` steps of
/// [`refine::refine`] (0: none), with the depth real grasps of such boxes reach left alone (the
/// calibration's [`refine::ALLOWED_SHARE`] quantile; 0 without a calibration), then [`assess`] and
/// the score. `cond_cam` is the raw condition of the frame the hands are in.
pub fn judge(
    hands: Vec<HandSample>,
    cond_cam: &[f32],
    calibration: Option<&QualityCalibration>,
    refine_steps: usize,
) -> Vec<JudgedGrasp> {
    let b = OrientedBox::from_condition(cond_cam);
    let scorer = calibration.map(|c| calibration::Scorer::new(c, &b));
    let allowed = scorer.as_ref().map_or(0.0, |s| s.typical_penetration_m(refine::ALLOWED_SHARE));
    hands
        .into_iter()
        .map(|h| {
            let hand =
                if refine_steps > 0 { refine::refine(&h, &b, allowed, refine_steps) } else { h };
            let quality = assess(&hand.joints, &b, calibration);
            let score = scorer.as_ref().map(|s| s.score(&quality));
            JudgedGrasp { hand, quality, score }
        })
        .collect()
}

/// The scores of judged grasps, when they have them (all or none do).
pub fn scores(grasps: &[JudgedGrasp]) -> Option<Vec<f64>> {
    grasps.iter().map(|g| g.score).collect()
}
