//! Refinement: a few descent steps on a small rigid correction of each grasp (a translation and a
//! rotation about the palm centre), never on the decoder. A rigid move cannot bend a finger, so it
//! mends what a small misplacement does: a hand sunk a few millimetres into the box, fingertips
//! hovering just off it.
//!
//! The correction (t, w) (w a rotation vector) minimises, in the box's frame,
//!
//! ```text
//! E = sum over solids s of max(0, depth_s - allowed)^2
//!   + CONTACT_WEIGHT * sum over fingertips f with |gap_f| <= PULL_RANGE of gap_f^2
//!   + TRANSLATION_WEIGHT * |t|^2 + ROTATION_WEIGHT * |w|^2
//! ```
//!
//! with `depth_s` the penetration of a joint sphere or bone capsule (its radius minus the signed
//! distance of its point nearest the box), `gap_f` a fingertip sphere's distance to the surface,
//! and `allowed` the depth real grasps of such boxes reach (from the calibration: a box is not the
//! object, so penetration that ground truth shows is left alone). Each step is a Gauss-Newton step
//! (the gradient preconditioned by the normal matrix of the residuals, 6 x 6), halved until the
//! energy falls; the nearest points are found anew at every step.

use nalgebra::{Matrix6, Rotation3, Vector3, Vector6};

use crate::geometry::{transform_hand, OrientedBox, RigidTransform};
use crate::layout::NUM_JOINTS;
use crate::sampler::HandSample;

use super::box_contact::{outward_normal, HandInBox};
use super::hand_shape::{joint_radius, joint_vectors, palm_centre, FINGERTIPS};

/// Fingertips within this distance (m) of the surface, either side, are pulled onto it.
pub const PULL_RANGE: f64 = 0.01;
/// Weight of the fingertip pull, beside penetration's 1 (both per m^2).
pub const CONTACT_WEIGHT: f64 = 0.5;
/// Cost of the correction: 5 mm of translation costs as much as 1.1 mm of excess penetration
/// (per m^2), and a tenth of a radian of rotation as much (per rad^2).
pub const TRANSLATION_WEIGHT: f64 = 0.05;
pub const ROTATION_WEIGHT: f64 = 1.25e-4;
/// The penetration left alone: the depth this share of the training grasps of such boxes stay within.
pub const ALLOWED_SHARE: f64 = 0.5;
/// Step halvings tried before a step is given up.
const HALVINGS: usize = 4;

/// A rigid correction in the box's frame: points move as `rotation * (p - centre) + centre + translation`.
#[derive(Debug, Clone, Copy)]
struct Correction {
    rotation: Rotation3<f64>,
    translation: Vector3<f64>,
}

impl Correction {
    fn apply(&self, p: &Vector3<f64>, centre: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * (p - centre) + centre + self.translation
    }

    fn stepped(&self, step: &Vector6<f64>) -> Correction {
        let turn = Rotation3::new(Vector3::new(step[3], step[4], step[5]));
        Correction {
            rotation: turn * self.rotation,
            translation: self.translation + Vector3::new(step[0], step[1], step[2]),
        }
    }

    fn parameters(&self) -> Vector6<f64> {
        let (t, w) = (self.translation, self.rotation.scaled_axis());
        Vector6::new(t.x, t.y, t.z, w.x, w.y, w.z)
    }
}

/// One residual of E: its value and its derivative by (t, w).
struct Residual {
    value: f64,
    gradient: Vector6<f64>,
}

fn residuals(hand: &HandInBox, centre: &Vector3<f64>, allowed: f64) -> Vec<Residual> {
    // moving a point p by (dt, dw) moves it by dt + dw x (p - centre); along the normal n that is
    // n . dt + (p - centre) x n . dw
    let along = |p: &Vector3<f64>, n: &Vector3<f64>, scale: f64| {
        let m = (p - centre).cross(n);
        Vector6::new(n.x, n.y, n.z, m.x, m.y, m.z) * scale
    };
    let mut out = Vec::new();
    for s in hand.solids() {
        let excess = s.radius - s.distance - allowed;
        if excess > 0.0 {
            let n = outward_normal(&s.nearest, hand.half_extents);
            out.push(Residual { value: excess, gradient: along(&s.nearest, &n, -1.0) });
        }
    }
    let w = CONTACT_WEIGHT.sqrt();
    for &tip in &FINGERTIPS {
        let p = hand.joints[tip];
        let gap = hand.signed_distance(&p) - joint_radius(tip);
        if gap.abs() <= PULL_RANGE {
            out.push(Residual {
                value: w * gap,
                gradient: along(&p, &outward_normal(&p, hand.half_extents), w),
            });
        }
    }
    out
}

fn regulariser() -> Vector6<f64> {
    let (t, r) = (TRANSLATION_WEIGHT, ROTATION_WEIGHT);
    Vector6::new(t, t, t, r, r, r)
}

fn energy(hand: &HandInBox, centre: &Vector3<f64>, allowed: f64, c: &Correction) -> f64 {
    let x = c.parameters();
    residuals(hand, centre, allowed).iter().map(|r| r.value * r.value).sum::<f64>()
        + x.component_mul(&x).dot(&regulariser())
}

/// The rigid correction (in the frame of `b`, that of the joints) that `steps` steps of the module
/// comment's descent give, for a grasp whose excess over `allowed_depth_m` of penetration is
/// penalised. The identity when nothing is to mend.
pub fn refine_correction(
    joints: &[[f32; 3]; NUM_JOINTS],
    b: &OrientedBox,
    allowed_depth_m: f64,
    steps: usize,
) -> RigidTransform {
    let start = HandInBox::new(&joint_vectors(joints), b);
    let centre = palm_centre(&start.joints);
    let moved = |c: &Correction| HandInBox {
        joints: start.joints.map(|p| c.apply(&p, &centre)),
        half_extents: start.half_extents,
    };
    let lambda = Matrix6::from_diagonal(&regulariser());
    let mut c = Correction { rotation: Rotation3::identity(), translation: Vector3::zeros() };
    let mut e = energy(&start, &centre, allowed_depth_m, &c);
    for _ in 0..steps {
        let hand = moved(&c);
        // rows of the moved hand: rotations about the moved palm centre
        let res = residuals(&hand, &(centre + c.translation), allowed_depth_m);
        if res.is_empty() && c.parameters() == Vector6::zeros() {
            break;
        }
        let mut normal = lambda;
        let mut gradient = lambda * c.parameters();
        for r in &res {
            normal += r.gradient * r.gradient.transpose();
            gradient += r.gradient * r.value;
        }
        let Some(step) = normal.cholesky().map(|ch| -ch.solve(&gradient)) else { break };
        let mut scale = 1.0;
        let accepted = (0..=HALVINGS).find_map(|_| {
            let next = c.stepped(&(step * scale));
            let next_e =
                energy(&moved(&next), &(centre + next.translation), allowed_depth_m, &next);
            scale *= 0.5;
            (next_e < e).then_some((next, next_e))
        });
        match accepted {
            Some((next, next_e)) => (c, e) = (next, next_e),
            None => break,
        }
    }
    in_camera_frame(&c, &centre, b)
}

/// The box-frame correction as a transform of the frame the box is given in.
fn in_camera_frame(c: &Correction, centre: &Vector3<f64>, b: &OrientedBox) -> RigidTransform {
    // local: x -> R x + (centre + t - R centre); camera: F o local o F^-1
    let local = RigidTransform {
        rotation: c.rotation,
        translation: centre + c.translation - c.rotation * centre,
    };
    b.frame.compose(&local).compose(&b.frame.inverse())
}

/// A hand moved by a correction: joints, MANO global rotation and translation alike.
pub fn corrected(hand: &HandSample, correction: &RigidTransform) -> HandSample {
    HandSample::from_vector(&transform_hand(correction, &hand.to_vector()))
}

/// `hand` refined against `b` (see [`refine_correction`]).
pub fn refine(
    hand: &HandSample,
    b: &OrientedBox,
    allowed_depth_m: f64,
    steps: usize,
) -> HandSample {
    corrected(hand, &refine_correction(&hand.joints, b, allowed_depth_m, steps))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::MANO_POSE_DIM;
    use crate::quality::assess;

    /// A flat hand lying on the box's +y face with its palm, sunk `sink` metres into it, fingers
    /// along -x and tips short of the far edge.
    fn hand_on_top(b: &OrientedBox, sink: f64) -> HandSample {
        let local = crate::quality::hand_shape::tests::flat_hand(0.0);
        // the thickest joints (the thumb's) reach `sink` into the box
        let top = b.half_extents[1] + crate::quality::hand_shape::THUMB_RADIUS - sink;
        let joints = local.map(|p| {
            let q = Vector3::new(p.x + 0.02, top, p.z);
            crate::geometry::from_vec3(b.frame.rotation * q + b.frame.translation)
        });
        HandSample { joints, mano_pose: [0.0; MANO_POSE_DIM], mano_trans: joints[0] }
    }

    #[test]
    fn refinement_lifts_a_sunk_hand_out_by_a_small_move() {
        let b = OrientedBox {
            frame: RigidTransform::from_axis_angle([0.3, 0.5, -0.2], [0.02, -0.01, -0.5]),
            half_extents: [0.08, 0.04, 0.06],
        };
        let sunk = hand_on_top(&b, 0.006);
        let before = assess(&sunk.joints, &b, None);
        assert!((before.penetration_depth_m - 0.006).abs() < 1e-6, "{before:?}");
        let refined = refine(&sunk, &b, 0.0, 5);
        let after = assess(&refined.joints, &b, None);
        assert!(
            after.penetration_depth_m < 0.001,
            "{:.4} -> {:.4} m",
            before.penetration_depth_m,
            after.penetration_depth_m
        );
        // the move is about the sinking, not a flight: the wrist moved some 6 mm
        let shift = (crate::geometry::to_vec3(refined.joints[0])
            - crate::geometry::to_vec3(sunk.joints[0]))
        .norm();
        assert!(shift > 0.004 && shift < 0.009, "wrist moved {shift} m");
        // penetration real grasps show is left alone: only the fingertips' pull lifts the hand then
        let allowed = assess(&refine(&sunk, &b, 0.007, 5).joints, &b, None);
        assert!(allowed.penetration_depth_m > after.penetration_depth_m + 0.001, "{allowed:?}");
        // MANO translation follows the wrist
        let offset = |h: &HandSample| {
            crate::geometry::to_vec3(h.joints[0]) - crate::geometry::to_vec3(h.mano_trans)
        };
        assert!((offset(&refined) - offset(&sunk)).norm() < 1e-6);
    }

    #[test]
    fn a_hand_off_the_box_is_left_where_it_is() {
        let b = OrientedBox { frame: RigidTransform::identity(), half_extents: [0.03, 0.03, 0.03] };
        let far = hand_on_top(&b, -0.1);
        let refined = refine(&far, &b, 0.0, 5);
        assert_eq!(refined.joints, far.joints);
    }
}
