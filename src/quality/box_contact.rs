//! A hand's solids against an oriented box: penetration, fingertip contact and thumb opposition.
//!
//! Everything is computed in the box's own frame ([`OrientedBox::to_local`]), where the box is
//! centred at the origin along the axes and [`signed_distance`] is exact (negative inside).

use nalgebra::Vector3;

use crate::geometry::{signed_distance, HalfExtents, OrientedBox};
use crate::layout::NUM_JOINTS;

use super::hand_shape::{bones, joint_radius, FINGERTIPS};

/// A fingertip touches the box when its sphere's surface lies within this distance (m) of the
/// box's surface, either side: GraspTTA's contact tolerance.
pub const CONTACT_TOLERANCE: f64 = 0.005;

/// How closely the deepest point of a bone is located (m along the bone): the depth is then
/// exact to this (the signed distance is 1-Lipschitz).
pub const SEGMENT_TOLERANCE: f64 = 1e-7;

/// A hand's joints in a box's frame, with that box's half extents.
#[derive(Debug, Clone)]
pub struct HandInBox {
    pub joints: [Vector3<f64>; NUM_JOINTS],
    pub half_extents: HalfExtents,
}

impl HandInBox {
    pub fn new(joints: &[Vector3<f64>; NUM_JOINTS], b: &OrientedBox) -> HandInBox {
        HandInBox { joints: joints.map(|p| b.to_local(&p)), half_extents: b.half_extents }
    }

    pub fn signed_distance(&self, p: &Vector3<f64>) -> f64 {
        signed_distance(p, self.half_extents)
    }

    /// Deepest penetration (m, 0 when none) of any joint sphere or bone capsule into the box.
    pub fn deepest_penetration(&self) -> f64 {
        self.solids().map(|s| s.radius - s.distance).fold(0.0, f64::max)
    }

    /// Every joint sphere and bone capsule with its nearest point to the box (the sphere's centre;
    /// the capsule axis's point of least signed distance) and that point's signed distance.
    pub fn solids(&self) -> impl Iterator<Item = Solid> + '_ {
        let spheres = (0..NUM_JOINTS).map(|j| Solid {
            kind: SolidKind::Joint(j),
            nearest: self.joints[j],
            distance: self.signed_distance(&self.joints[j]),
            radius: joint_radius(j),
        });
        let capsules = bones().into_iter().map(|bone| {
            let (a, b) = (self.joints[bone.parent], self.joints[bone.child]);
            let (t, distance) = segment_min_signed_distance(&a, &b, self.half_extents);
            Solid { kind: SolidKind::Bone { parent: bone.parent, child: bone.child, at: t }, nearest: a + t * (b - a), distance, radius: bone.radius }
        });
        spheres.chain(capsules)
    }

    /// Signed distance (m) of each fingertip sphere's surface to the box's surface, in the order
    /// thumb, index, middle, ring, little (negative: the sphere reaches into the box).
    pub fn fingertip_gaps(&self) -> [f64; 5] {
        FINGERTIPS.map(|t| self.signed_distance(&self.joints[t]) - joint_radius(t))
    }

    /// Fingertips in contact (|gap| within [`CONTACT_TOLERANCE`]), thumb, index, middle, ring, little.
    pub fn fingertip_contact(&self) -> [bool; 5] {
        self.fingertip_gaps().map(|g| g.abs() <= CONTACT_TOLERANCE)
    }

    /// Whether the thumb opposes another finger across the box: its tip and at least one other
    /// fingertip touch the box ([`HandInBox::fingertip_contact`]) where the box's outward normals
    /// ([`outward_normal`]) point apart (negative dot product): they press on opposite sides of it.
    pub fn thumb_opposed(&self, contact: &[bool; 5]) -> bool {
        if !contact[0] {
            return false;
        }
        let thumb = outward_normal(&self.joints[FINGERTIPS[0]], self.half_extents);
        (1..5).any(|f| contact[f] && outward_normal(&self.joints[FINGERTIPS[f]], self.half_extents).dot(&thumb) < 0.0)
    }
}

/// What a solid of the hand is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SolidKind {
    Joint(usize),
    /// The capsule of the bone between two joints; `at` in [0, 1] places its nearest point.
    Bone { parent: usize, child: usize, at: f64 },
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solid {
    pub kind: SolidKind,
    /// Its point nearest the box's surface (box frame): a sphere's centre, a point on a capsule's axis.
    pub nearest: Vector3<f64>,
    /// Signed distance (m) of that point to the box.
    pub distance: f64,
    pub radius: f64,
}

/// The point of segment `a`-`b` (box frame) of least signed distance to a box centred at the
/// origin: its parameter t in [0, 1] and that distance. The signed distance of a convex body is a
/// convex function, so along a segment it has a single valley: a golden-section search finds it
/// to [`SEGMENT_TOLERANCE`], and the ends are checked too.
pub fn segment_min_signed_distance(a: &Vector3<f64>, b: &Vector3<f64>, h: HalfExtents) -> (f64, f64) {
    let f = |t: f64| signed_distance(&(a + t * (b - a)), h);
    let length = (b - a).norm();
    let (fa, fb) = (f(0.0), f(1.0));
    let mut best = if fa <= fb { (0.0, fa) } else { (1.0, fb) };
    // 1-Lipschitz: no point of the segment lies deeper than this, so a bone far off is settled
    if length < SEGMENT_TOLERANCE || 0.5 * (fa + fb - length) >= best.1 {
        return best;
    }
    const INV_PHI: f64 = 0.618_033_988_749_894_9;
    let (mut lo, mut hi) = (0.0, 1.0);
    let mut c = hi - INV_PHI * (hi - lo);
    let mut d = lo + INV_PHI * (hi - lo);
    let (mut fc, mut fd) = (f(c), f(d));
    while (hi - lo) * length > SEGMENT_TOLERANCE {
        if fc <= fd {
            hi = d;
            d = c;
            fd = fc;
            c = hi - INV_PHI * (hi - lo);
            fc = f(c);
        } else {
            lo = c;
            c = d;
            fc = fd;
            d = lo + INV_PHI * (hi - lo);
            fd = f(d);
        }
    }
    let t = 0.5 * (lo + hi);
    let ft = f(t);
    if ft < best.1 {
        best = (t, ft);
    }
    best
}

/// The box's outward normal at a point (box frame): the gradient of the signed distance. Outside,
/// the unit vector from the box's nearest point; inside, the normal of the nearest face.
pub fn outward_normal(p: &Vector3<f64>, h: HalfExtents) -> Vector3<f64> {
    let q = Vector3::from_fn(|i, _| p[i].abs() - h[i]);
    let sign = |i: usize| if p[i] < 0.0 { -1.0 } else { 1.0 };
    let out = Vector3::from_fn(|i, _| sign(i) * q[i].max(0.0));
    match out.norm() {
        n if n > 0.0 => out / n,
        _ => {
            let i = q.imax();
            Vector3::from_fn(|k, _| if k == i { sign(i) } else { 0.0 })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::RigidTransform;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_deepest_point_of_a_segment_matches_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for case in 0..400 {
            let h = [rng.gen_range(0.005..0.1), rng.gen_range(0.005..0.1), rng.gen_range(0.005..0.1)];
            let point = |rng: &mut ChaCha8Rng| Vector3::from_fn(|i, _| rng.gen_range(-2.0..2.0) * h[i] + rng.gen_range(-0.02..0.02));
            let (a, b) = (point(&mut rng), point(&mut rng));
            let (t, d) = segment_min_signed_distance(&a, &b, h);
            let brute = (0..=100_000).map(|k| signed_distance(&(a + (k as f64 / 1e5) * (b - a)), h)).fold(f64::INFINITY, f64::min);
            // never below the truth (it is a value at a point); above it by at most the search's
            // tolerance (brute force itself lies above the truth by up to its sampling step)
            assert!(d <= brute + SEGMENT_TOLERANCE, "case {case}: {d} above brute force {brute}");
            assert!(d >= brute - (b - a).norm() * 1e-5 - 1e-9, "case {case}: {d} far below {brute}");
            assert!((signed_distance(&(a + t * (b - a)), h) - d).abs() < 1e-12);
        }
    }

    #[test]
    fn a_bone_through_the_box_is_as_deep_as_the_box_is_half_thick() {
        let h = [0.05, 0.03, 0.02];
        // a segment through the centre along y: its deepest point is 2 cm inside (the z faces)
        let (t, d) = segment_min_signed_distance(&Vector3::new(0.0, -0.1, 0.0), &Vector3::new(0.0, 0.1, 0.0), h);
        assert!((d + 0.02).abs() < 1e-9 && (0.45..=0.55).contains(&t), "{t} {d}");
        // one passing 1 cm off the +x face: 1 cm, wherever along the face
        let (_, d) = segment_min_signed_distance(&Vector3::new(0.06, -0.02, 0.0), &Vector3::new(0.06, 0.02, 0.0), h);
        assert!((d - 0.01).abs() < 1e-9);
    }

    #[test]
    fn normals_point_out_of_the_nearest_face_or_from_the_nearest_point() {
        let h = [0.05, 0.03, 0.02];
        assert_eq!(outward_normal(&Vector3::new(0.0, 0.0, 0.019), h), Vector3::new(0.0, 0.0, 1.0));
        assert_eq!(outward_normal(&Vector3::new(-0.049, 0.0, 0.0), h), Vector3::new(-1.0, 0.0, 0.0));
        let corner = outward_normal(&Vector3::new(0.06, 0.04, 0.0), h);
        assert!((corner - Vector3::new(1.0, 1.0, 0.0).normalize()).norm() < 1e-12);
        // the gradient of the signed distance, by finite differences
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..200 {
            let p = Vector3::from_fn(|i, _| rng.gen_range(-1.8..1.8) * h[i]);
            let g = Vector3::from_fn(|i, _| {
                let e = Vector3::from_fn(|k, _| if k == i { 1e-7 } else { 0.0 });
                (signed_distance(&(p + e), h) - signed_distance(&(p - e), h)) / 2e-7
            });
            assert!((g - outward_normal(&p, h)).norm() < 1e-5, "{p:?}: {g:?}");
        }
    }

    #[test]
    fn a_hands_deepest_penetration_matches_dense_sampling_of_its_solids() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let h = [0.04, 0.03, 0.05];
        for case in 0..100 {
            let joints: [Vector3<f64>; NUM_JOINTS] = std::array::from_fn(|_| Vector3::from_fn(|i, _| rng.gen_range(-1.5..1.5) * h[i]));
            let hand = HandInBox { joints, half_extents: h };
            let spheres = (0..NUM_JOINTS).map(|j| joint_radius(j) - signed_distance(&joints[j], h));
            let capsules = bones().into_iter().flat_map(|b| {
                (0..=2000).map(move |k| b.radius - signed_distance(&(joints[b.parent] + (k as f64 / 2000.0) * (joints[b.child] - joints[b.parent])), h))
            });
            let brute = spheres.chain(capsules).fold(0.0, f64::max);
            let depth = hand.deepest_penetration();
            assert!(depth >= brute - 1e-7 && depth <= brute + 1e-4, "case {case}: {depth} against {brute}");
        }
    }

    #[test]
    fn fingertips_touch_within_five_millimetres_and_the_thumb_opposes_across_the_box() {
        let h = [0.03, 0.05, 0.04];
        // every joint far above the box but the thumb and index tips, placed by hand, and the
        // joints before them, 3 cm out from them along the face's normal
        let mut joints = [Vector3::new(0.0, 0.3, 0.0); NUM_JOINTS];
        let thumb_r = joint_radius(FINGERTIPS[0]);
        let finger_r = joint_radius(FINGERTIPS[1]);
        let place = |joints: &mut [Vector3<f64>; NUM_JOINTS], thumb_gap: f64, index_x: f64, index_gap: f64| {
            joints[FINGERTIPS[0]] = Vector3::new(h[0] + thumb_r + thumb_gap, 0.0, 0.0);
            joints[FINGERTIPS[1]] = Vector3::new(index_x * (h[0] + finger_r + index_gap), 0.01, 0.0);
            joints[15] = joints[FINGERTIPS[0]] + Vector3::new(0.03, 0.0, 0.0);
            joints[3] = joints[FINGERTIPS[1]] + Vector3::new(0.03 * index_x, 0.0, 0.0);
        };
        // a pinch across the box: thumb on +x, index on -x 3 mm off
        place(&mut joints, 0.0, -1.0, 0.003);
        let pinch = HandInBox { joints, half_extents: h };
        let contact = pinch.fingertip_contact();
        assert_eq!(contact, [true, true, false, false, false]);
        assert!(pinch.thumb_opposed(&contact));
        assert!((pinch.fingertip_gaps()[1] - 0.003).abs() < 1e-12);
        // the index 6 mm off: no longer touching, no longer opposed; pressed 4 mm in: touching
        place(&mut joints, 0.0, -1.0, 0.006);
        let off = HandInBox { joints, half_extents: h };
        assert_eq!(off.fingertip_contact()[1], false);
        assert!(!off.thumb_opposed(&off.fingertip_contact()));
        place(&mut joints, -0.004, -1.0, 0.0);
        let pressed = HandInBox { joints, half_extents: h };
        assert_eq!(pressed.fingertip_contact()[..2], [true, true]);
        assert!((pressed.deepest_penetration() - 0.004).abs() < 1e-12);
        // both on the +x face: touching, not opposed
        place(&mut joints, 0.0, 1.0, 0.0);
        let same_side = HandInBox { joints, half_extents: h };
        assert_eq!(same_side.fingertip_contact()[..2], [true, true]);
        assert!(!same_side.thumb_opposed(&same_side.fingertip_contact()));
    }

    #[test]
    fn a_box_frame_moves_with_the_box() {
        // the same hand-made hand and box, both rotated and moved: the same figures
        let frame = RigidTransform::from_axis_angle([0.4, -1.1, 0.7], [0.1, 0.05, -0.6]);
        let b = OrientedBox { frame, half_extents: [0.04, 0.06, 0.03] };
        let local: [Vector3<f64>; NUM_JOINTS] = std::array::from_fn(|j| Vector3::new(0.05 - 0.004 * j as f64, 0.01 * (j % 5) as f64, 0.035));
        let world = local.map(|p| frame.rotation * p + frame.translation);
        let moved = HandInBox::new(&world, &b);
        let direct = HandInBox { joints: local, half_extents: b.half_extents };
        assert!((moved.deepest_penetration() - direct.deepest_penetration()).abs() < 1e-9);
        assert_eq!(moved.fingertip_contact(), direct.fingertip_contact());
    }
}
