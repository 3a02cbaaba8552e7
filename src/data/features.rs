//! Feature frames: the raw camera-frame features of HO-3D, and the same features in the object's
//! own frame, centred on its box (see [`box_frame`]), in which one hand fits every object pose.
//! Everything here works on raw (unstandardised) values.

use serde::{Deserialize, Serialize};

use crate::geometry::{box_frame, transform_condition, transform_hand};
use crate::layout::{condition, hand};

/// The frame the hand features and the condition are expressed in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum FeatureFrame {
    /// The object's own frame (its rotation from objRot), centred on its box: generalises across
    /// object poses.
    Object,
    /// The camera frame, as the dissertation did.
    Camera,
}

/// The condition and hand of one frame in the model's feature frame.
pub fn to_model_frame(
    frame: FeatureFrame,
    hand_cam: &[f32],
    cond_cam: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    match frame {
        FeatureFrame::Camera => (hand_cam.to_vec(), cond_cam.to_vec()),
        FeatureFrame::Object => {
            let to_object = box_frame(cond_cam).inverse();
            (transform_hand(&to_object, hand_cam), transform_condition(&to_object, cond_cam))
        }
    }
}

/// The condition alone in the model's feature frame (what the decoder sees at serving time).
pub fn condition_in_model_frame(frame: FeatureFrame, cond_cam: &[f32]) -> Vec<f32> {
    match frame {
        FeatureFrame::Camera => cond_cam.to_vec(),
        FeatureFrame::Object => transform_condition(&box_frame(cond_cam).inverse(), cond_cam),
    }
}

/// Maps a raw hand decoded in the model's frame back to the camera frame of the given condition.
pub fn hand_to_camera_frame(frame: FeatureFrame, cond_cam: &[f32], hand_model: &[f32]) -> Vec<f32> {
    match frame {
        FeatureFrame::Camera => hand_model.to_vec(),
        FeatureFrame::Object => transform_hand(&box_frame(cond_cam), hand_model),
    }
}

/// Row-major `[N, 114]` hands and `[N, 30]` conditions, both in the model's frame.
pub fn matrices_in_frame(
    frame: FeatureFrame,
    hands_cam: &[f32],
    conds_cam: &[f32],
) -> (Vec<f32>, Vec<f32>) {
    let mut hands = Vec::with_capacity(hands_cam.len());
    let mut conds = Vec::with_capacity(conds_cam.len());
    for (h, c) in hands_cam.chunks_exact(hand::DIM).zip(conds_cam.chunks_exact(condition::DIM)) {
        let (h2, c2) = to_model_frame(frame, h, c);
        hands.extend(h2);
        conds.extend(c2);
    }
    (hands, conds)
}
