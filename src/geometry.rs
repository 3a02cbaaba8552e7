//! Rigid transforms of hands and objects: axis-angle, quaternions, and the object's own frame.
//!
//! HO-3D gives the object pose as `objRot` (axis-angle) and `objTrans`, so that a point `p` of the
//! object model lies at `R p + t` in the camera frame. A hand expressed in the object's frame is the
//! same hand seen by an observer riding on the object: it generalises across object poses, because the
//! decoder no longer has to learn each pose anew.
//!
//! MANO places the hand by rotating the rest hand about its wrist joint `J0` (which depends on the
//! shape) and then adding `handTrans`, so `joints[0] = J0 + handTrans`. A rigid change of frame moves
//! the wrist but not `J0`; the translation is therefore carried as `wrist' - J0` with
//! `J0 = joints[0] - handTrans` read off the hand itself. That keeps the 114 values consistent with
//! MANO in every frame and makes camera -> object -> camera exact.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::layout::{condition, hand, NUM_CORNERS, NUM_JOINTS};

/// A rigid transform `x -> rotation * x + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RigidTransform {
    pub rotation: Rotation3<f64>,
    pub translation: Vector3<f64>,
}

impl RigidTransform {
    pub fn identity() -> Self {
        Self { rotation: Rotation3::identity(), translation: Vector3::zeros() }
    }

    /// The object-to-camera transform of an HO-3D frame, from `objRot` (axis-angle) and `objTrans`.
    pub fn from_axis_angle(axis_angle: [f32; 3], translation: [f32; 3]) -> Self {
        Self { rotation: axis_angle_to_rotation(axis_angle), translation: to_vec3(translation) }
    }

    pub fn inverse(&self) -> Self {
        let rotation = self.rotation.inverse();
        Self { rotation, translation: -(rotation * self.translation) }
    }

    pub fn apply(&self, p: [f32; 3]) -> [f32; 3] {
        from_vec3(self.rotation * to_vec3(p) + self.translation)
    }

    /// `self` after `other`: x -> self(other(x)).
    pub fn compose(&self, other: &RigidTransform) -> Self {
        Self {
            rotation: self.rotation * other.rotation,
            translation: self.rotation * other.translation + self.translation,
        }
    }
}

/// HO-3D frames are OpenGL-style (x right, y up, z backwards); ROS camera optical frames are
/// x right, y down, z forward. The two differ by diag(1, -1, -1), a rotation of pi about x,
/// which is its own inverse.
pub fn opengl_from_optical() -> RigidTransform {
    RigidTransform {
        rotation: Rotation3::from_matrix_unchecked(Matrix3::from_diagonal(&Vector3::new(
            1.0, -1.0, -1.0,
        ))),
        translation: Vector3::zeros(),
    }
}

pub fn to_vec3(p: [f32; 3]) -> Vector3<f64> {
    Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64)
}

pub fn from_vec3(v: Vector3<f64>) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

pub fn axis_angle_to_rotation(axis_angle: [f32; 3]) -> Rotation3<f64> {
    Rotation3::new(to_vec3(axis_angle))
}

/// The axis-angle of a rotation, with the angle in [0, pi]. Goes through a quaternion:
/// `Rotation3::scaled_axis` returns zero for half turns, which the optical frame is made of.
pub fn rotation_to_axis_angle(rotation: &Rotation3<f64>) -> [f32; 3] {
    from_vec3(UnitQuaternion::from_rotation_matrix(rotation).scaled_axis())
}

/// Quaternion (x, y, z, w) to axis-angle. The caller is responsible for rejecting a zero quaternion;
/// any other is normalised here.
pub fn quaternion_to_axis_angle(xyzw: [f64; 4]) -> [f32; 3] {
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
        xyzw[3], xyzw[0], xyzw[1], xyzw[2],
    ));
    from_vec3(q.scaled_axis())
}

/// Axis-angle to a unit quaternion (x, y, z, w).
pub fn axis_angle_to_quaternion(axis_angle: [f32; 3]) -> [f64; 4] {
    let q = UnitQuaternion::from_scaled_axis(to_vec3(axis_angle));
    [q.i, q.j, q.k, q.w]
}

/// The angle in radians between two rotations given as axis-angles.
pub fn rotation_angle_between(a: [f32; 3], b: [f32; 3]) -> f64 {
    axis_angle_to_rotation(a).angle_to(&axis_angle_to_rotation(b))
}

fn read3(v: &[f32], at: usize) -> [f32; 3] {
    [v[at], v[at + 1], v[at + 2]]
}

fn write3(v: &mut [f32], at: usize, p: [f32; 3]) {
    v[at..at + 3].copy_from_slice(&p);
}

/// The wrist joint of a 114-value hand vector.
pub fn wrist(hand_vec: &[f32]) -> [f32; 3] {
    read3(hand_vec, hand::JOINTS.start)
}

/// Moves a raw (unstandardised) 114-value hand vector by a rigid transform: joints move as points, the
/// global rotation is composed with the transform's rotation, the 15 local rotations are unchanged,
/// and the MANO translation follows the wrist (see the module comment).
pub fn transform_hand(t: &RigidTransform, hand_vec: &[f32]) -> Vec<f32> {
    assert_eq!(hand_vec.len(), hand::DIM, "a hand vector has {} values", hand::DIM);
    let mut out = hand_vec.to_vec();
    let global = axis_angle_to_rotation(read3(hand_vec, hand::GLOBAL_ROT.start));
    write3(&mut out, hand::GLOBAL_ROT.start, rotation_to_axis_angle(&(t.rotation * global)));
    for j in 0..NUM_JOINTS {
        let at = hand::JOINTS.start + 3 * j;
        write3(&mut out, at, t.apply(read3(hand_vec, at)));
    }
    let rest_wrist = to_vec3(wrist(hand_vec)) - to_vec3(read3(hand_vec, hand::TRANS.start));
    let moved_wrist = to_vec3(wrist(&out));
    write3(&mut out, hand::TRANS.start, from_vec3(moved_wrist - rest_wrist));
    out
}

/// Moves a raw 30-value condition (object pose and box corners) by a rigid transform of the frame.
pub fn transform_condition(t: &RigidTransform, cond: &[f32]) -> Vec<f32> {
    assert_eq!(cond.len(), condition::DIM, "a condition has {} values", condition::DIM);
    let mut out = cond.to_vec();
    let object = RigidTransform::from_axis_angle(
        read3(cond, condition::ROT.start),
        read3(cond, condition::TRANS.start),
    );
    let moved = t.compose(&object);
    write3(&mut out, condition::TRANS.start, from_vec3(moved.translation));
    write3(&mut out, condition::ROT.start, rotation_to_axis_angle(&moved.rotation));
    for c in 0..NUM_CORNERS {
        let at = condition::CORNERS.start + 3 * c;
        write3(&mut out, at, t.apply(read3(cond, at)));
    }
    out
}

/// The object-to-camera transform described by a raw condition.
pub fn object_pose(cond: &[f32]) -> RigidTransform {
    RigidTransform::from_axis_angle(
        read3(cond, condition::ROT.start),
        read3(cond, condition::TRANS.start),
    )
}

/// The object's frame moved to the centre of its box: the object's rotation, with the mean of the
/// eight corners as origin. Grasps on the same face of different objects then sit at comparable
/// places (a side grasp is half a box width from the origin whatever the model's own origin).
pub fn box_frame(cond: &[f32]) -> RigidTransform {
    let mut centre = Vector3::zeros();
    for c in 0..NUM_CORNERS {
        centre += to_vec3(read3(cond, condition::CORNERS.start + 3 * c));
    }
    RigidTransform {
        rotation: axis_angle_to_rotation(read3(cond, condition::ROT.start)),
        translation: centre / NUM_CORNERS as f64,
    }
}

/// Half extents (m) of an axis-aligned box centred at the origin.
pub type HalfExtents = [f64; 3];

/// Half extents of the box of a raw condition in the box frame (its corners' largest coordinates;
/// at least 0.1 mm, so that no ratio of sizes divides by zero).
pub fn half_extents(cond: &[f32]) -> HalfExtents {
    let mut h = [0f64; 3];
    for corner in cond[condition::CORNERS.range()].chunks_exact(3) {
        (0..3).for_each(|i| h[i] = h[i].max(corner[i].abs() as f64));
    }
    h.map(|v| v.max(1e-4))
}

/// Signed distance (m) of a point to the surface of a box centred at the origin along the axes:
/// negative inside, exact everywhere (Euclidean outside, distance to the nearest face inside).
pub fn signed_distance(p: &Vector3<f64>, h: HalfExtents) -> f64 {
    let q = Vector3::from_fn(|i, _| p[i].abs() - h[i]);
    let outside = q.map(|v| v.max(0.0)).norm();
    outside + q.max().min(0.0)
}

/// The sign (-1 or +1) of box axis `axis` at corner `k` in HO-3D's `objCorners3D` order: x slowest,
/// z fastest, minus before plus (corner 0 is (-x, -y, -z), corner 1 (-x, -y, +z), corner 7 (+x, +y, +z)).
pub fn corner_sign(k: usize, axis: usize) -> f64 {
    if k >> (2 - axis) & 1 == 1 {
        1.0
    } else {
        -1.0
    }
}

/// An oriented box: its frame (box axes as the rotation's columns, its centre as the origin) and
/// its half extents along those axes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OrientedBox {
    pub frame: RigidTransform,
    pub half_extents: HalfExtents,
}

impl OrientedBox {
    /// The box of a raw condition: the object's rotation, centred on the mean of its corners,
    /// with the corners' extents in that frame (as HO-3D boxes are built: `R rest + t` of a box
    /// aligned with the object's axes).
    pub fn from_condition(cond: &[f32]) -> OrientedBox {
        let frame = box_frame(cond);
        OrientedBox {
            frame,
            half_extents: half_extents(&transform_condition(&frame.inverse(), cond)),
        }
    }

    /// The eight corners in HO-3D `objCorners3D` order ([`corner_sign`]).
    pub fn corners(&self) -> [[f32; 3]; NUM_CORNERS] {
        std::array::from_fn(|k| {
            let local = Vector3::from_fn(|i, _| corner_sign(k, i) * self.half_extents[i]);
            from_vec3(self.frame.rotation * local + self.frame.translation)
        })
    }

    /// A point in the box's own frame.
    pub fn to_local(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.frame.rotation.inverse() * (p - self.frame.translation)
    }

    /// Signed distance (m) of a point to the box's surface: negative inside.
    pub fn signed_distance(&self, p: &Vector3<f64>) -> f64 {
        signed_distance(&self.to_local(p), self.half_extents)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_hand() -> Vec<f32> {
        let mut h: Vec<f32> = (0..hand::DIM).map(|i| ((i as f32) * 0.37).sin() * 0.3).collect();
        // a wrist somewhere in front of an OpenGL camera, joints around it
        for j in 0..NUM_JOINTS {
            let at = hand::JOINTS.start + 3 * j;
            h[at] = 0.05 + 0.01 * j as f32;
            h[at + 1] = -0.02 + 0.003 * j as f32;
            h[at + 2] = -0.5 - 0.002 * j as f32;
        }
        h
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
    }

    #[test]
    fn an_oriented_box_has_ho3d_corners_and_an_exact_signed_distance() {
        let frame = RigidTransform::from_axis_angle([0.3, -0.7, 1.1], [0.05, -0.02, -0.5]);
        let b = OrientedBox { frame, half_extents: [0.05, 0.03, 0.02] };
        let corners = b.corners();
        // corner 0 is (-,-,-), corner 1 differs in z only, corner 4 in x only: x slowest, z fastest
        let local = |k: usize| b.to_local(&to_vec3(corners[k]));
        assert!((local(0) - Vector3::new(-0.05, -0.03, -0.02)).norm() < 1e-6);
        assert!((local(1) - Vector3::new(-0.05, -0.03, 0.02)).norm() < 1e-6);
        assert!((local(4) - Vector3::new(0.05, -0.03, -0.02)).norm() < 1e-6);
        // the box read back from a condition of those corners is the same box
        let mut cond = vec![0f32; condition::DIM];
        write3(&mut cond, condition::TRANS.start, [0.05, -0.02, -0.5]);
        write3(&mut cond, condition::ROT.start, [0.3, -0.7, 1.1]);
        corners
            .iter()
            .enumerate()
            .for_each(|(k, c)| write3(&mut cond, condition::CORNERS.start + 3 * k, *c));
        let back = OrientedBox::from_condition(&cond);
        assert!(
            back.half_extents.iter().zip([0.05, 0.03, 0.02]).all(|(a, b)| (a - b).abs() < 1e-6),
            "{:?}",
            back.half_extents
        );
        // inside: minus the distance to the nearest face; outside along a face normal and past a corner
        let at = |l: Vector3<f64>| frame.rotation * l + frame.translation;
        assert!((b.signed_distance(&at(Vector3::new(0.0, 0.0, 0.015))) + 0.005).abs() < 1e-9);
        assert!((b.signed_distance(&at(Vector3::new(0.0, 0.04, 0.0))) - 0.01).abs() < 1e-9);
        assert!((b.signed_distance(&at(Vector3::new(0.08, 0.07, 0.02))) - 0.05).abs() < 1e-9);
    }

    #[test]
    fn camera_object_camera_is_identity() {
        let pose = RigidTransform::from_axis_angle([0.4, -1.2, 2.0], [0.1, -0.05, -0.6]);
        let h = sample_hand();
        let in_object = transform_hand(&pose.inverse(), &h);
        let back = transform_hand(&pose, &in_object);
        assert!(max_diff(&h, &back) < 1e-5, "round trip differs by {}", max_diff(&h, &back));
        // the hand really moved: it is near the origin in the object's frame
        assert!(to_vec3(wrist(&in_object)).norm() < 0.2);
    }

    #[test]
    fn mano_translation_keeps_the_rest_wrist_offset() {
        let pose = RigidTransform::from_axis_angle([0.0, 1.0, 0.0], [0.0, 0.0, -0.5]);
        let h = sample_hand();
        let moved = transform_hand(&pose, &h);
        let offset = |v: &[f32]| to_vec3(wrist(v)) - to_vec3(read3(v, hand::TRANS.start));
        assert!((offset(&h) - offset(&moved)).norm() < 1e-6);
        // local rotations are untouched
        assert_eq!(&h[hand::LOCAL_ROT.range()], &moved[hand::LOCAL_ROT.range()]);
    }

    /// A condition with an object pose in front of the camera (corners still zero), and that pose.
    fn posed_condition() -> (Vec<f32>, RigidTransform) {
        let mut c = vec![0.0f32; condition::DIM];
        c[0..3].copy_from_slice(&[0.1, 0.2, -0.7]);
        c[3..6].copy_from_slice(&[0.3, 0.2, -0.9]);
        let pose = object_pose(&c);
        (c, pose)
    }

    #[test]
    fn object_in_its_own_frame_sits_at_the_origin() {
        let (mut c, pose) = posed_condition();
        let rest = [[0.05f32, 0.1, 0.02], [-0.05, 0.1, 0.02]];
        for (k, r) in rest.iter().cycle().take(NUM_CORNERS).enumerate() {
            write3(&mut c, condition::CORNERS.start + 3 * k, pose.apply(*r));
        }
        let own = transform_condition(&pose.inverse(), &c);
        assert!(max_diff(&own[0..6], &[0.0; 6]) < 1e-6);
        for (k, r) in rest.iter().cycle().take(NUM_CORNERS).enumerate() {
            assert!(max_diff(&read3(&own, condition::CORNERS.start + 3 * k), r) < 1e-6);
        }
    }

    #[test]
    fn the_box_frame_is_centred_on_the_corners() {
        let (mut c, pose) = posed_condition();
        // a box whose centre is off the model's origin
        for k in 0..NUM_CORNERS {
            let corner = [
                if k & 1 == 0 { 0.01 } else { 0.09 },
                if k & 2 == 0 { -0.1 } else { 0.1 },
                if k & 4 == 0 { 0.0 } else { 0.04 },
            ];
            write3(&mut c, condition::CORNERS.start + 3 * k, pose.apply(corner));
        }
        let own = transform_condition(&box_frame(&c).inverse(), &c);
        let mut sum = [0f32; 3];
        for k in 0..NUM_CORNERS {
            let p = read3(&own, condition::CORNERS.start + 3 * k);
            (0..3).for_each(|i| sum[i] += p[i]);
            assert!(
                (p[0].abs() - 0.04).abs() < 1e-6
                    && (p[1].abs() - 0.1).abs() < 1e-6
                    && (p[2].abs() - 0.02).abs() < 1e-6,
                "{p:?}"
            );
        }
        assert!(sum.iter().all(|v| v.abs() < 1e-5));
        // the rotation part is the identity in the box frame
        assert!(max_diff(&own[3..6], &[0.0; 3]) < 1e-6);
    }

    #[test]
    fn quaternion_and_axis_angle_agree() {
        let aa = [0.3f32, -0.8, 1.9];
        let q = axis_angle_to_quaternion(aa);
        let back = quaternion_to_axis_angle(q);
        assert!(max_diff(&aa, &back) < 1e-6);
        // a scaled quaternion is the same rotation
        let scaled = quaternion_to_axis_angle([q[0] * 3.0, q[1] * 3.0, q[2] * 3.0, q[3] * 3.0]);
        assert!(max_diff(&aa, &scaled) < 1e-6);
        assert!(rotation_angle_between(aa, back) < 1e-6);
    }

    #[test]
    fn half_turns_keep_their_axis_angle() {
        for aa in
            [[std::f32::consts::PI, 0.0, 0.0], [0.0, 0.0, std::f32::consts::PI], [0.0, 0.0, 0.0]]
        {
            let back = rotation_to_axis_angle(&axis_angle_to_rotation(aa));
            assert!(rotation_angle_between(aa, back) < 1e-6, "{aa:?} came back as {back:?}");
        }
        let optical = rotation_to_axis_angle(&opengl_from_optical().rotation);
        assert!((to_vec3(optical).norm() - std::f64::consts::PI).abs() < 1e-6, "{optical:?}");
    }

    #[test]
    fn optical_and_opengl_differ_by_a_half_turn_about_x() {
        let t = opengl_from_optical();
        assert_eq!(t.apply([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0]);
        let twice = t.compose(&t);
        assert!((twice.rotation.matrix() - Matrix3::identity()).norm() < 1e-12);
    }
}
