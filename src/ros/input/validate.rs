//! Input validation and the model's condition: every way an input can be unusable has a reason
//! with a counter name, and a good pose + box pair becomes an [`ObjectCondition`] in the model's
//! OpenGL camera frame.

use nalgebra::{Matrix3, SymmetricEigen, Vector3 as NVector3};

use crate::geometry::quaternion_to_axis_angle;
use crate::layout::NUM_CORNERS;
use crate::ros::diagnostics::reasons::Reason;
use crate::ros::msgs::{ObjectBox, Point, Pose, PoseStamped, Quaternion, Time};
use crate::ros::params::InputConvention;
use crate::sampler::ObjectCondition;

/// A rejected input: the reason and a sentence for the log.
#[derive(Debug, Clone, PartialEq)]
pub struct Invalid {
    pub reason: Reason,
    pub detail: String,
}

pub(crate) fn invalid(reason: Reason, detail: impl Into<String>) -> Invalid {
    Invalid { reason, detail: detail.into() }
}

/// Quaternions this far from unit length are normalised with a warning (beyond float rounding).
const UNIT_TOLERANCE: f64 = 1e-3;
/// Quaternions shorter than this carry no rotation.
const ZERO_QUATERNION: f64 = 1e-6;
/// A box thinner than this (m) in some direction has no volume: no object is 0.1 mm thin.
pub(crate) const MIN_BOX_EXTENT: f64 = 1e-4;

/// What a good pose message told us besides being good.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseCheck {
    /// The quaternion was not of unit length and will be normalised.
    pub normalised: bool,
}

pub(crate) fn check_stamp(t: &Time) -> Result<(), Invalid> {
    if t.is_normalised() {
        Ok(())
    } else {
        Err(invalid(Reason::BadStamp, format!("stamp nanosec {} is not below 1e9", t.nanosec)))
    }
}

pub(crate) fn finite(values: &[f64]) -> bool {
    values.iter().all(|v| v.is_finite())
}

/// Checks one pose message on its own.
pub fn check_pose(msg: &PoseStamped) -> Result<PoseCheck, Invalid> {
    check_stamp(&msg.header.stamp)?;
    check_pose_values(&msg.pose)
}

/// Checks a pose's numbers: finite, with a rotation.
pub fn check_pose_values(pose: &Pose) -> Result<PoseCheck, Invalid> {
    let p = pose.position;
    if !finite(&[p.x, p.y, p.z]) {
        return Err(invalid(
            Reason::NonFinite,
            format!("position ({}, {}, {}) is not finite", p.x, p.y, p.z),
        ));
    }
    let q = pose.orientation;
    if !finite(&[q.x, q.y, q.z, q.w]) {
        return Err(invalid(
            Reason::NonFinite,
            format!("orientation ({}, {}, {}, {}) is not finite", q.x, q.y, q.z, q.w),
        ));
    }
    let norm = (q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w).sqrt();
    if norm < ZERO_QUATERNION {
        return Err(invalid(Reason::ZeroQuaternion, "orientation is the zero quaternion"));
    }
    Ok(PoseCheck { normalised: (norm - 1.0).abs() > UNIT_TOLERANCE })
}

/// Checks one box message on its own.
pub fn check_box(msg: &ObjectBox) -> Result<(), Invalid> {
    check_stamp(&msg.header.stamp)?;
    if let Some((k, c)) = msg.corners.iter().enumerate().find(|(_, c)| !finite(&c.to_array())) {
        return Err(invalid(
            Reason::NonFinite,
            format!("corner {k} ({}, {}, {}) is not finite", c.x, c.y, c.z),
        ));
    }
    let extent = thinnest_extent(&msg.corners);
    if extent < MIN_BOX_EXTENT {
        return Err(invalid(
            Reason::DegenerateBox,
            format!("corners span no volume (thinnest extent {extent:.2e} m)"),
        ));
    }
    Ok(())
}

/// Twice the smallest standard deviation of the corners over all directions: for a box of sides
/// a <= b <= c it is a.
fn thinnest_extent(corners: &[Point; NUM_CORNERS]) -> f64 {
    let pts: Vec<NVector3<f64>> = corners.iter().map(|c| NVector3::new(c.x, c.y, c.z)).collect();
    let mean = pts.iter().sum::<NVector3<f64>>() / pts.len() as f64;
    let cov = pts.iter().map(|p| (p - mean) * (p - mean).transpose()).sum::<Matrix3<f64>>()
        / pts.len() as f64;
    let smallest = SymmetricEigen::new(cov).eigenvalues.min().max(0.0);
    2.0 * smallest.sqrt()
}

/// Checks a pose and box as a pair and builds the model's condition in the OpenGL frame.
pub fn build_condition(
    pose: &PoseStamped,
    boxed: &ObjectBox,
    convention: InputConvention,
    max_box_offset: f64,
) -> Result<ObjectCondition, Invalid> {
    if pose.header.frame_id != boxed.header.frame_id {
        return Err(invalid(
            Reason::FrameMismatch,
            format!(
                "pose frame {:?} differs from box frame {:?}",
                pose.header.frame_id, boxed.header.frame_id
            ),
        ));
    }
    let p = pose.pose.position;
    let centre = NVector3::new(p.x, p.y, p.z);
    let (k, far) = boxed
        .corners
        .iter()
        .map(|c| (NVector3::new(c.x, c.y, c.z) - centre).norm())
        .enumerate()
        .fold((0, 0.0), |best, (k, d)| if d > best.1 { (k, d) } else { best });
    if far > max_box_offset {
        return Err(invalid(
            Reason::BoxTooFar,
            format!("corner {k} is {far:.3} m from the pose position (max_box_offset {max_box_offset} m)"),
        ));
    }
    Ok(condition_in_model_frame(&pose.pose, &boxed.corners, convention))
}

/// The model's condition of an object pose and its box corners, both given in the input's frame:
/// objTrans and objRot from the pose, the corners as given, all turned into the model's OpenGL
/// frame by the input's convention.
pub fn condition_in_model_frame(
    pose: &Pose,
    corners: &[Point; NUM_CORNERS],
    convention: InputConvention,
) -> ObjectCondition {
    let (to_gl, q) = match convention {
        InputConvention::OpenGl => (identity as fn(Point) -> Point, pose.orientation),
        InputConvention::Optical => {
            (optical_to_opengl as fn(Point) -> Point, optical_to_opengl_rotation(pose.orientation))
        }
    };
    let f32s = |p: Point| [p.x as f32, p.y as f32, p.z as f32];
    ObjectCondition {
        obj_trans: f32s(to_gl(pose.position)),
        obj_rot: quaternion_to_axis_angle(q.to_xyzw()),
        corners: corners.map(|c| f32s(to_gl(c))),
    }
}

fn identity(p: Point) -> Point {
    p
}

/// diag(1, -1, -1), the change from a ROS optical frame to an OpenGL one (and back).
fn optical_to_opengl(p: Point) -> Point {
    Point { x: p.x, y: -p.y, z: -p.z }
}

/// The object's orientation seen from the OpenGL frame: the half turn about x composed with it,
/// as quaternions (exact for the identity, whose rotation matrix would be a half turn, which
/// matrix-based axis-angle extraction loses).
fn optical_to_opengl_rotation(q: Quaternion) -> Quaternion {
    // (0, 1, 0, 0) * (w, x, y, z) in (w, x, y, z) order
    Quaternion { x: q.w, y: -q.z, z: q.y, w: -q.x }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geometry::axis_angle_to_quaternion;
    use crate::ros::msgs::Header;

    /// A 10 x 6 x 4 cm box at `centre`, axis-aligned, in HO-3D corner order.
    pub(crate) fn box_at(centre: [f64; 3], stamp: Time, frame: &str) -> ObjectBox {
        let half = [0.05, 0.03, 0.02];
        let corners = std::array::from_fn(|k| {
            let s = |axis: usize| crate::geometry::corner_sign(k, axis);
            Point {
                x: centre[0] + s(0) * half[0],
                y: centre[1] + s(1) * half[1],
                z: centre[2] + s(2) * half[2],
            }
        });
        ObjectBox {
            header: Header { stamp, frame_id: frame.into() },
            object_name: "003_cracker_box".into(),
            corners,
        }
    }

    pub(crate) fn pose_at(
        centre: [f64; 3],
        axis_angle: [f32; 3],
        stamp: Time,
        frame: &str,
    ) -> PoseStamped {
        let q = axis_angle_to_quaternion(axis_angle);
        PoseStamped {
            header: Header { stamp, frame_id: frame.into() },
            pose: Pose {
                position: Point { x: centre[0], y: centre[1], z: centre[2] },
                orientation: Quaternion { x: q[0], y: q[1], z: q[2], w: q[3] },
            },
        }
    }

    const C: [f64; 3] = [0.05, -0.02, -0.5];

    #[test]
    fn good_input_builds_the_condition() {
        let t = Time::new(1, 0);
        let pose = pose_at(C, [0.1, 0.2, 0.3], t, "cam");
        assert_eq!(check_pose(&pose), Ok(PoseCheck { normalised: false }));
        let b = box_at(C, t, "cam");
        assert_eq!(check_box(&b), Ok(()));
        let cond = build_condition(&pose, &b, InputConvention::OpenGl, 0.5).unwrap();
        assert_eq!(cond.obj_trans, [0.05, -0.02, -0.5]);
        assert!((cond.obj_rot[2] - 0.3).abs() < 1e-6);
        let want = [0.1f32, 0.01, -0.48];
        assert!(
            cond.corners[7].iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6),
            "{:?}",
            cond.corners[7]
        );
    }

    #[test]
    fn optical_input_is_turned_into_opengl() {
        let t = Time::new(1, 0);
        let optical = [0.05, 0.02, 0.5];
        let pose = pose_at(optical, [0.0, 0.0, 0.0], t, "cam");
        let cond =
            build_condition(&pose, &box_at(optical, t, "cam"), InputConvention::Optical, 0.5)
                .unwrap();
        assert_eq!(cond.obj_trans, [0.05, -0.02, -0.5]);
        // the object's frame is unchanged, so its rotation is now the half turn about x
        assert!((cond.obj_rot[0].abs() - std::f32::consts::PI).abs() < 1e-5, "{:?}", cond.obj_rot);
        assert!(cond.corners.iter().all(|c| c[2] < -0.4));
    }

    #[test]
    fn the_optical_conversion_agrees_with_the_rigid_transform() {
        use crate::geometry::{opengl_from_optical, rotation_angle_between, transform_condition};
        let t = Time::new(1, 0);
        let optical = [0.05, 0.02, 0.5];
        let pose = pose_at(optical, [0.4, -1.0, 0.7], t, "cam");
        let b = box_at(optical, t, "cam");
        let gl = build_condition(&pose, &b, InputConvention::Optical, 0.5).unwrap();
        let raw = build_condition(&pose, &b, InputConvention::OpenGl, 0.5).unwrap();
        let moved = ObjectCondition::from_vector(&transform_condition(
            &opengl_from_optical(),
            &raw.to_vector(),
        ));
        assert!(rotation_angle_between(gl.obj_rot, moved.obj_rot) < 1e-5);
        assert_eq!(gl.corners, moved.corners);
        assert_eq!(gl.obj_trans, moved.obj_trans);
    }

    #[test]
    fn bad_poses_are_rejected_with_their_reason() {
        let t = Time::new(1, 0);
        let reason = |p: PoseStamped| check_pose(&p).unwrap_err().reason;
        let mut p = pose_at(C, [0.0; 3], t, "cam");
        p.pose.position.y = f64::NAN;
        assert_eq!(reason(p), Reason::NonFinite);
        let mut p = pose_at(C, [0.0; 3], t, "cam");
        p.pose.orientation.w = f64::INFINITY;
        assert_eq!(reason(p), Reason::NonFinite);
        let mut p = pose_at(C, [0.0; 3], t, "cam");
        p.pose.orientation = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 };
        assert_eq!(reason(p), Reason::ZeroQuaternion);
        let mut p = pose_at(C, [0.0; 3], Time::new(1, 1_000_000_000), "cam");
        p.header.stamp.nanosec = 2_000_000_000;
        assert_eq!(reason(p), Reason::BadStamp);
    }

    #[test]
    fn a_scaled_quaternion_is_normalised() {
        let mut p = pose_at(C, [0.0, 0.5, 0.0], Time::new(1, 0), "cam");
        let q = &mut p.pose.orientation;
        (q.x, q.y, q.z, q.w) = (q.x * 2.0, q.y * 2.0, q.z * 2.0, q.w * 2.0);
        assert_eq!(check_pose(&p), Ok(PoseCheck { normalised: true }));
        let cond =
            build_condition(&p, &box_at(C, Time::new(1, 0), "cam"), InputConvention::OpenGl, 0.5)
                .unwrap();
        assert!((cond.obj_rot[1] - 0.5).abs() < 1e-6);
    }

    #[test]
    fn bad_boxes_are_rejected_with_their_reason() {
        let t = Time::new(1, 0);
        let mut b = box_at(C, t, "cam");
        b.corners[3].z = f64::NEG_INFINITY;
        assert_eq!(check_box(&b).unwrap_err().reason, Reason::NonFinite);
        let mut b = box_at(C, t, "cam");
        b.corners = [Point { x: 0.1, y: 0.1, z: -0.5 }; NUM_CORNERS];
        assert_eq!(check_box(&b).unwrap_err().reason, Reason::DegenerateBox);
        // flat: every corner on one plane
        let mut b = box_at(C, t, "cam");
        b.corners.iter_mut().for_each(|c| c.z = -0.5);
        assert_eq!(check_box(&b).unwrap_err().reason, Reason::DegenerateBox);
    }

    #[test]
    fn pair_checks() {
        let t = Time::new(1, 0);
        let pose = pose_at(C, [0.0; 3], t, "cam");
        let e = build_condition(&pose, &box_at(C, t, "other"), InputConvention::OpenGl, 0.5)
            .unwrap_err();
        assert_eq!(e.reason, Reason::FrameMismatch);
        let far = [C[0] + 1.0, C[1], C[2]];
        let e = build_condition(&pose, &box_at(far, t, "cam"), InputConvention::OpenGl, 0.5)
            .unwrap_err();
        assert_eq!(e.reason, Reason::BoxTooFar);
        assert!(e.detail.contains("max_box_offset"), "{}", e.detail);
    }

    #[test]
    fn reason_names_are_distinct() {
        let mut names: Vec<&str> = Reason::ALL.iter().map(|r| r.name()).collect();
        names.sort();
        names.dedup();
        assert_eq!(names.len(), Reason::ALL.len());
    }
}
