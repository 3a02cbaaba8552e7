//! A parallel-jaw gripper grasp for every generated hand: where a two-finger gripper closes to
//! hold the object as the hand does. Pure math: no ROS.
//!
//! # The formula
//!
//! All points are in the frame of the hand's joints (that of the answer). Let `J[k]` be joint `k`
//! (HO-3D order: 0 wrist; tips: 16 thumb, 17 index, 18 middle, 19 ring, 20 little) and `contact`
//! the fingertip contact of `quality` (thumb, index, middle, ring, little: |signed distance to the
//! box - tip radius| <= 5 mm).
//!
//! 1. **Contact points.** The thumb's is `T = J[16]`. The opposing point `V`: if two or more of the
//!    index, middle, ring and little tips are in contact, a *power* grasp, `V` = the mean of those
//!    tips (a virtual finger); otherwise a *pinch*, `V = J[17]` (the index tip, in contact or not).
//! 2. **Centre and width.** `c = (T + V) / 2`, `width = |T - V|` (m).
//! 3. **Closing axis** `y = (T - V) / width`, from the opposing finger(s) towards the thumb. If
//!    `width < 1e-9`: `y = unit(J[1] - J[7])` (across the palm, little knuckle to index knuckle).
//! 4. **Approach** `z`: `a = c - J[0]` (wrist to centre) made orthogonal to `y`,
//!    `z = unit(a - (a . y) y)`. If that has length below 1e-9: the same with `a = P - J[0]`,
//!    `P` the palm centre (the mean of `J[0]`, `J[1]`, `J[4]`, `J[7]`, `J[10]`); if still below,
//!    `z = unit(y x e)` with `e` the unit axis along which `|y|` is smallest (first such axis).
//! 5. **Third axis** `x = y x z` (right-handed: the rotation's columns are x, y, z).
//! 6. **Poses.** The tool centre point is `c`. The pose's position (the gripper's parent link) is
//!    `c - tcp_offset * z`; its orientation the rotation with columns (x, y, z), as a unit
//!    quaternion (x, y, z, w) with `w >= 0`. The pre-grasp pose has the same orientation and
//!    position `c - (tcp_offset + pregrasp_distance) * z`.
//! 7. **Feasibility**: `width <= max_width`.
//!
//! This is MoveIt's grasp-pose habit as `grasp_pose_msgs/GripperGrasp` states it: z approaches, y
//! closes, the pose is that of the link a planner moves.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
use serde::Serialize;

use crate::layout::NUM_JOINTS;
use crate::quality::hand_shape::{joint_vectors, palm_centre, FINGERTIPS};

/// Widest opening (m) by default: a Franka Hand's 80 mm.
pub const DEFAULT_MAX_WIDTH: f64 = 0.08;
/// Fingertip centre to the parent link along the approach (m) by default: a Franka Hand's
/// 0.1034 m from `panda_hand` to its fingertip centre.
pub const DEFAULT_TCP_OFFSET: f64 = 0.1034;
/// Distance (m) back along the approach of the pre-grasp pose by default.
pub const DEFAULT_PREGRASP_DISTANCE: f64 = 0.1;

/// Below this length (m) a vector gives no direction.
const DEGENERATE: f64 = 1e-9;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GripperParams {
    pub max_width: f64,
    pub tcp_offset: f64,
    pub pregrasp_distance: f64,
}

impl Default for GripperParams {
    fn default() -> Self {
        GripperParams {
            max_width: DEFAULT_MAX_WIDTH,
            tcp_offset: DEFAULT_TCP_OFFSET,
            pregrasp_distance: DEFAULT_PREGRASP_DISTANCE,
        }
    }
}

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GripperError {
    #[error("{name} is {value}: expected {expected}")]
    BadParameter { name: &'static str, value: f64, expected: &'static str },
}

impl GripperParams {
    /// Checked parameters: a positive maximum width, finite offsets, a non-negative pre-grasp distance.
    pub fn new(
        max_width: f64,
        tcp_offset: f64,
        pregrasp_distance: f64,
    ) -> Result<GripperParams, GripperError> {
        let bad = |name, value, expected| Err(GripperError::BadParameter { name, value, expected });
        if !(max_width.is_finite() && max_width > 0.0) {
            return bad("gripper_max_width", max_width, "a positive width in metres");
        }
        if !tcp_offset.is_finite() {
            return bad("gripper_tcp_offset", tcp_offset, "a finite offset in metres");
        }
        if !(pregrasp_distance.is_finite() && pregrasp_distance >= 0.0) {
            return bad("pregrasp_distance", pregrasp_distance, "a distance of at least 0 metres");
        }
        Ok(GripperParams { max_width, tcp_offset, pregrasp_distance })
    }
}

/// PINCH: thumb against the index tip; POWER: thumb against a virtual finger (values as the message's).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[repr(u8)]
pub enum GripMode {
    Pinch = 0,
    Power = 1,
}

/// A pose: position (m) and orientation as a unit quaternion (x, y, z, w), w >= 0.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pose {
    pub position: [f64; 3],
    pub orientation: [f64; 4],
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GripperGrasp {
    /// The parent link's pose at the grasp.
    pub pose: Pose,
    /// The same orientation, `pregrasp_distance` back along the approach.
    pub pregrasp_pose: Pose,
    /// Unit approach (the pose's z axis).
    pub approach: [f64; 3],
    /// Distance (m) between the two contact points.
    pub width: f64,
    pub mode: GripMode,
    /// `width <= max_width`.
    pub feasible: bool,
    /// The contact points (for drawing the jaws): the thumb's, and the opposing finger's or
    /// virtual finger's.
    pub thumb_point: [f64; 3],
    pub finger_point: [f64; 3],
}

/// The gripper grasp of one hand (the module comment's formula).
pub fn gripper_grasp(
    joints: &[[f32; 3]; NUM_JOINTS],
    fingertip_contact: &[bool; 5],
    params: &GripperParams,
) -> GripperGrasp {
    let j = joint_vectors(joints);
    let thumb = j[FINGERTIPS[0]];
    let touching: Vec<Vector3<f64>> =
        (1..5).filter(|&f| fingertip_contact[f]).map(|f| j[FINGERTIPS[f]]).collect();
    let (mode, finger) = match touching.len() {
        n if n >= 2 => (GripMode::Power, touching.iter().sum::<Vector3<f64>>() / n as f64),
        _ => (GripMode::Pinch, j[FINGERTIPS[1]]),
    };
    let centre = 0.5 * (thumb + finger);
    let width = (thumb - finger).norm();
    let y = match width >= DEGENERATE {
        true => (thumb - finger) / width,
        false => unit_or(j[1] - j[7], Vector3::x()),
    };
    let across = |a: Vector3<f64>| a - a.dot(&y) * y;
    let z = [across(centre - j[0]), across(palm_centre(&j) - j[0])]
        .into_iter()
        .find(|v| v.norm() >= DEGENERATE)
        .map(|v| v.normalize())
        .unwrap_or_else(|| {
            let e = Vector3::ith(y.abs().imin(), 1.0);
            y.cross(&e).normalize()
        });
    let x = y.cross(&z);
    let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    let q = UnitQuaternion::from_rotation_matrix(&rotation);
    let sign = if q.w < 0.0 { -1.0 } else { 1.0 };
    let orientation = [sign * q.i, sign * q.j, sign * q.k, sign * q.w];
    let origin = centre - params.tcp_offset * z;
    let pregrasp = origin - params.pregrasp_distance * z;
    GripperGrasp {
        pose: Pose { position: origin.into(), orientation },
        pregrasp_pose: Pose { position: pregrasp.into(), orientation },
        approach: z.into(),
        width,
        mode,
        feasible: width <= params.max_width,
        thumb_point: thumb.into(),
        finger_point: finger.into(),
    }
}

fn unit_or(v: Vector3<f64>, fallback: Vector3<f64>) -> Vector3<f64> {
    if v.norm() >= DEGENERATE {
        v.normalize()
    } else {
        fallback
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A hand of hand-placed joints: wrist at the origin, knuckles 8 cm along +x (index at +y),
    /// and the five tips where given; the other joints midway, which the formula never reads.
    fn hand(tips: [[f32; 3]; 5]) -> [[f32; 3]; NUM_JOINTS] {
        let mut j = [[0.0f32; 3]; NUM_JOINTS];
        for (k, y) in [(1, 0.03f32), (4, 0.01), (10, -0.01), (7, -0.03)] {
            j[k] = [0.08, y, 0.0];
        }
        for (f, &t) in FINGERTIPS.iter().enumerate() {
            j[t] = tips[f];
        }
        j
    }

    fn v(p: [f64; 3]) -> Vector3<f64> {
        Vector3::from(p)
    }

    fn rotation_of(p: &Pose) -> Rotation3<f64> {
        let [x, y, z, w] = p.orientation;
        UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z)).to_rotation_matrix()
    }

    #[test]
    fn a_pinch_closes_thumb_against_index_and_approaches_from_the_wrist() {
        // thumb tip at z = +2 cm, index tip at z = -2 cm, both 12 cm out from the wrist
        let tips = [
            [0.12, 0.0, 0.02],
            [0.12, 0.0, -0.02],
            [0.10, -0.01, 0.0],
            [0.10, -0.02, 0.0],
            [0.09, -0.03, 0.0],
        ];
        let contact = [true, true, false, false, false];
        let params = GripperParams { max_width: 0.08, tcp_offset: 0.1, pregrasp_distance: 0.05 };
        let g = gripper_grasp(&hand(tips), &contact, &params);
        assert_eq!(g.mode, GripMode::Pinch);
        assert!((g.width - 0.04).abs() < 1e-7 && g.feasible);
        let r = rotation_of(&g.pose);
        // y closes towards the thumb (+z of the hand), z approaches along +x, x = y cross z
        assert!((r * Vector3::y() - Vector3::z()).norm() < 1e-6, "{r}");
        assert!((r * Vector3::z() - Vector3::x()).norm() < 1e-6);
        assert!((r * Vector3::x() - Vector3::y()).norm() < 1e-6);
        assert!((v(g.approach) - Vector3::x()).norm() < 1e-6);
        // the parent link sits tcp_offset behind the centre (0.12, 0, 0); the pre-grasp 5 cm further
        assert!((v(g.pose.position) - Vector3::new(0.02, 0.0, 0.0)).norm() < 1e-6);
        assert!((v(g.pregrasp_pose.position) - Vector3::new(-0.03, 0.0, 0.0)).norm() < 1e-6);
        assert_eq!(g.pose.orientation, g.pregrasp_pose.orientation);
        assert!(g.pose.orientation[3] >= 0.0);
    }

    #[test]
    fn a_power_grasp_closes_against_the_mean_of_the_touching_fingers() {
        // thumb on one side of a 10 cm wide box, three fingers on the other, the little finger off
        let tips = [
            [0.1, 0.05, 0.06],
            [0.1, 0.05, -0.05],
            [0.1, 0.02, -0.05],
            [0.1, -0.01, -0.05],
            [0.05, 0.0, 0.0],
        ];
        let contact = [true, true, true, true, false];
        let g = gripper_grasp(&hand(tips), &contact, &GripperParams::default());
        assert_eq!(g.mode, GripMode::Power);
        assert!((v(g.finger_point) - Vector3::new(0.1, 0.02, -0.05)).norm() < 1e-7);
        let expected_width: f64 =
            (Vector3::new(0.1, 0.05, 0.06) - Vector3::new(0.1, 0.02, -0.05)).norm();
        assert!((g.width - expected_width).abs() < 1e-7);
        assert!(!g.feasible, "{} m is wider than 8 cm", g.width);
        // the approach is orthogonal to the closing axis and points away from the wrist
        let r = rotation_of(&g.pose);
        let (y, z) = (r * Vector3::y(), r * Vector3::z());
        assert!(y.dot(&z).abs() < 1e-9);
        assert!((y - (v(g.thumb_point) - v(g.finger_point)).normalize()).norm() < 1e-9);
        let centre = 0.5 * (v(g.thumb_point) + v(g.finger_point));
        assert!(z.dot(&centre) > 0.0);
        assert!((v(g.pose.position) + DEFAULT_TCP_OFFSET * z - centre).norm() < 1e-9);
        // one touching finger only: a pinch against the index tip
        let pinch = gripper_grasp(
            &hand(tips),
            &[true, false, true, false, false],
            &GripperParams::default(),
        );
        assert_eq!(pinch.mode, GripMode::Pinch);
        assert!((v(pinch.finger_point) - Vector3::new(0.1, 0.05, -0.05)).norm() < 1e-7);
    }

    #[test]
    fn degenerate_hands_still_get_a_right_handed_frame() {
        // thumb on the index tip, and the centre straight along the closing axis from the wrist
        for tips in [
            [[0.1f32, 0.0, 0.0]; 5],
            [[0.0, 0.0, 0.05], [0.0, 0.0, 0.01], [0.0; 3], [0.0; 3], [0.0; 3]],
        ] {
            let g = gripper_grasp(
                &hand(tips),
                &[true, true, false, false, false],
                &GripperParams::default(),
            );
            let r = rotation_of(&g.pose).into_inner();
            assert!(
                (r.transpose() * r - Matrix3::identity()).norm() < 1e-9
                    && (r.determinant() - 1.0).abs() < 1e-9,
                "{r}"
            );
            assert!(g.pose.position.iter().all(|c| c.is_finite()));
        }
    }

    #[test]
    fn parameters_are_checked() {
        assert!(GripperParams::new(0.08, 0.1, 0.1).is_ok());
        assert!(GripperParams::new(0.0, 0.1, 0.1).is_err());
        assert!(GripperParams::new(0.08, f64::NAN, 0.1).is_err());
        assert!(GripperParams::new(0.08, 0.1, -0.01).is_err());
    }
}
