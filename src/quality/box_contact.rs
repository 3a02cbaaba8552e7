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
            Solid {
                kind: SolidKind::Bone { parent: bone.parent, child: bone.child, at: t },
                nearest: a + t * (b - a),
                distance,
                radius: bone.radius,
            }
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
        (1..5).any(|f| {
            contact[f]
                && outward_normal(&self.joints[FINGERTIPS[f]], self.half_extents).dot(&thumb) < 0.0
        })
    }
}

/// What a solid of the hand is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SolidKind {
    Joint(usize),
    /// The capsule of the bone between two joints; `at` in [0, 1] places its nearest point.
    Bone {
        parent: usize,
        child: usize,
        at: f64,
    },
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
/// origin: its parameter t in [0, 1] and that distance, exact (no search tolerance).
///
/// The signed distance of a convex body is convex, so along a segment it has one valley, and on a
/// box each side of the surface is simple enough to solve in closed form:
/// - outside, the squared distance is a sum of per-axis clamped squares whose derivative is
///   piecewise linear between the 6 parameters where the segment crosses a face plane
///   ([`least_outside_distance`]);
/// - inside, the distance is the largest of 6 linear functions of t, whose least value lies at an
///   end or where two of them cross ([`deepest_inside`]).
///
/// Where a whole stretch of the segment is equally near (a bone parallel to a face), the middle of
/// that stretch is returned, so that the answer is symmetric in `a` and `b`.
pub fn segment_min_signed_distance(
    a: &Vector3<f64>,
    b: &Vector3<f64>,
    h: HalfExtents,
) -> (f64, f64) {
    let d = b - a;
    let (fa, fb) = (signed_distance(a, h), signed_distance(b, h));
    let ends = if fa <= fb { (0.0, fa) } else { (1.0, fb) };
    // 1-Lipschitz: no point of the segment lies deeper than this, so a bone far off is settled
    if 0.5 * (fa + fb - d.norm()) >= ends.1 {
        return ends;
    }
    let t = match least_outside_distance(a, &d, h) {
        Some(t) => t,
        None => deepest_inside(a, &d, h),
    };
    let at_t = signed_distance(&(a + t * d), h);
    // an end is as near only within rounding when the least value stretches to it (a bone lying
    // along a face): keep the middle then, so that the answer does not depend on the direction
    if at_t <= ends.1 + ROUNDING {
        (t, at_t)
    } else {
        ends
    }
}

/// Distances (m) closer than this are the same distance computed by different roundings.
const ROUNDING: f64 = 1e-12;

/// Axis index of a parameter that lies on no face plane.
const NO_AXIS: usize = 3;

/// The parameter in [0, 1] of the point of `a + t d` nearest the box when the segment stays
/// outside it, or None when it touches or enters the box.
///
/// Minimises F(t) = sum_i max(|a_i + t d_i| - h_i, 0)^2, whose derivative F' is continuous,
/// non-decreasing and linear between the knots where a coordinate crosses +-h_i (and the ends):
/// the least value is where F' crosses zero, interpolated between the two knots around it.
fn least_outside_distance(a: &Vector3<f64>, d: &Vector3<f64>, h: HalfExtents) -> Option<f64> {
    // F'(t) / 2; at a knot on a face of axis `on_face`, that axis's term is 0 by definition (a
    // direct evaluation may leave rounding there, which would make F' look non-monotone)
    let slope = |t: f64, on_face: usize| -> f64 {
        (0..3)
            .filter(|&i| i != on_face)
            .map(|i| {
                let p = a[i] + t * d[i];
                d[i] * p.signum() * (p.abs() - h[i]).max(0.0)
            })
            .sum()
    };
    // F' is monotone, so the knots need no sorting: the zero lies between the last knot below it
    // and the first at or above it. `lo` is where F' reaches 0, `hi` where it leaves 0; between
    // them F is flat at its least value (a bone parallel to a face).
    let (mut below, mut at_or_above) = ((f64::NEG_INFINITY, 0.0), (f64::INFINITY, 0.0));
    let (mut at_or_below, mut above) = ((f64::NEG_INFINITY, 0.0), (f64::INFINITY, 0.0));
    let mut visit = |t: f64, on_face: usize| {
        let s = slope(t, on_face);
        if s < 0.0 && t > below.0 {
            below = (t, s)
        }
        if s >= 0.0 && t < at_or_above.0 {
            at_or_above = (t, s)
        }
        if s <= 0.0 && t > at_or_below.0 {
            at_or_below = (t, s)
        }
        if s > 0.0 && t < above.0 {
            above = (t, s)
        }
    };
    visit(0.0, NO_AXIS);
    visit(1.0, NO_AXIS);
    for i in 0..3 {
        if d[i] != 0.0 {
            for face in [h[i], -h[i]] {
                let t = (face - a[i]) / d[i];
                if t > 0.0 && t < 1.0 {
                    visit(t, i);
                }
            }
        }
    }
    let zero_between = |(t0, s0): (f64, f64), (t1, s1): (f64, f64)| t0 - s0 * (t1 - t0) / (s1 - s0);
    let lo = if below.0 == f64::NEG_INFINITY {
        0.0
    } else if at_or_above.0 == f64::INFINITY {
        1.0
    } else {
        zero_between(below, at_or_above)
    };
    let hi = if above.0 == f64::INFINITY {
        1.0
    } else if at_or_below.0 == f64::NEG_INFINITY {
        0.0
    } else {
        zero_between(at_or_below, above)
    };
    let t = (0.5 * (lo + hi)).clamp(0.0, 1.0);
    let outside = (0..3).any(|i| (a[i] + t * d[i]).abs() > h[i]);
    outside.then_some(t)
}

/// The parameter in [0, 1] of the deepest point of `a + t d` for a segment that reaches the box.
///
/// Inside the box the signed distance is g(t) = max_i (|a_i + t d_i| - h_i): the upper envelope
/// of 6 lines, +-(a_i + t d_i) - h_i, convex and piecewise linear. Its least value on [0, 1] lies
/// at an end or where two of those lines cross. Returns the middle of the candidates within
/// rounding of the least value.
fn deepest_inside(a: &Vector3<f64>, d: &Vector3<f64>, h: HalfExtents) -> f64 {
    let g =
        |t: f64| (0..3).map(|i| (a[i] + t * d[i]).abs() - h[i]).fold(f64::NEG_INFINITY, f64::max);
    // each line as offset + t * rate
    let lines: [(f64, f64); 6] = std::array::from_fn(|k| {
        let (i, sign) = (k / 2, if k % 2 == 0 { 1.0 } else { -1.0 });
        (sign * a[i] - h[i], sign * d[i])
    });
    let (mut least, mut lo, mut hi) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY);
    let mut visit = |t: f64| {
        let v = g(t);
        if v < least - ROUNDING {
            (least, lo, hi) = (v, t, t);
        } else if v <= least + ROUNDING {
            least = least.min(v);
            (lo, hi) = (lo.min(t), hi.max(t));
        }
    };
    visit(0.0);
    visit(1.0);
    for (j, &(o0, r0)) in lines.iter().enumerate() {
        for &(o1, r1) in &lines[j + 1..] {
            if r0 != r1 {
                let t = (o1 - o0) / (r0 - r1);
                if t > 0.0 && t < 1.0 {
                    visit(t);
                }
            }
        }
    }
    0.5 * (lo + hi)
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
            let h =
                [rng.gen_range(0.005..0.1), rng.gen_range(0.005..0.1), rng.gen_range(0.005..0.1)];
            let point = |rng: &mut ChaCha8Rng| {
                Vector3::from_fn(|i, _| {
                    rng.gen_range(-2.0..2.0) * h[i] + rng.gen_range(-0.02..0.02)
                })
            };
            let (a, b) = (point(&mut rng), point(&mut rng));
            let (t, d) = segment_min_signed_distance(&a, &b, h);
            let brute = (0..=100_000)
                .map(|k| signed_distance(&(a + (k as f64 / 1e5) * (b - a)), h))
                .fold(f64::INFINITY, f64::min);
            // never below the truth (it is a value at a point), nor above any sampled point's
            // (brute force itself lies above the truth by up to its sampling step)
            assert!(d <= brute + 1e-12, "case {case}: {d} above brute force {brute}");
            assert!(
                d >= brute - (b - a).norm() * 1e-5 - 1e-9,
                "case {case}: {d} far below {brute}"
            );
            assert!((signed_distance(&(a + t * (b - a)), h) - d).abs() < 1e-12);
        }
    }

    #[test]
    fn a_bone_through_the_box_is_as_deep_as_the_box_is_half_thick() {
        let h = [0.05, 0.03, 0.02];
        // a segment through the centre along y: its deepest point is 2 cm inside (the z faces)
        let (t, d) = segment_min_signed_distance(
            &Vector3::new(0.0, -0.1, 0.0),
            &Vector3::new(0.0, 0.1, 0.0),
            h,
        );
        assert!((d + 0.02).abs() < 1e-9 && (0.45..=0.55).contains(&t), "{t} {d}");
        // one passing 1 cm off the +x face: 1 cm all along, so the middle of the segment
        let (t, d) = segment_min_signed_distance(
            &Vector3::new(0.06, -0.02, 0.0),
            &Vector3::new(0.06, 0.02, 0.0),
            h,
        );
        assert!((d - 0.01).abs() < 1e-15 && t == 0.5, "{t} {d}");
        // one 5 mm under the +y face, from inside the box out through the +x face: 5 mm deep
        // from its start to x = 4.5 cm (t = 0.65), so the middle of that stretch
        let (t, d) = segment_min_signed_distance(
            &Vector3::new(-0.02, 0.025, 0.0),
            &Vector3::new(0.08, 0.025, 0.0),
            h,
        );
        assert!((d + 0.005).abs() < 1e-15 && (t - 0.325).abs() < 1e-12, "{t} {d}");
    }

    #[test]
    fn a_segment_and_its_reverse_are_nearest_the_box_at_the_same_point() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for case in 0..2000 {
            let h =
                [rng.gen_range(0.005..0.1), rng.gen_range(0.005..0.1), rng.gen_range(0.005..0.1)];
            let a = Vector3::from_fn(|i, _| rng.gen_range(-1.5..1.5) * h[i]);
            // some along a box axis, as a bone lying on a face is
            let mut d = Vector3::from_fn(|_, _| rng.gen_range(-0.05..0.05));
            if case % 4 == 0 {
                d[case % 3] = 0.0;
            }
            let b = a + d;
            let ((t, dist), (u, back)) =
                (segment_min_signed_distance(&a, &b, h), segment_min_signed_distance(&b, &a, h));
            assert!((dist - back).abs() < 1e-15, "case {case}: {dist} against {back}");
            assert!(
                (a + t * d - (b - u * d)).norm() < 1e-9,
                "case {case}: t {t}, reversed {u}, {a:?} {b:?} {h:?} {dist} {back}"
            );
        }
    }

    #[test]
    fn normals_point_out_of_the_nearest_face_or_from_the_nearest_point() {
        let h = [0.05, 0.03, 0.02];
        assert_eq!(outward_normal(&Vector3::new(0.0, 0.0, 0.019), h), Vector3::new(0.0, 0.0, 1.0));
        assert_eq!(
            outward_normal(&Vector3::new(-0.049, 0.0, 0.0), h),
            Vector3::new(-1.0, 0.0, 0.0)
        );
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
            let joints: [Vector3<f64>; NUM_JOINTS] =
                std::array::from_fn(|_| Vector3::from_fn(|i, _| rng.gen_range(-1.5..1.5) * h[i]));
            let hand = HandInBox { joints, half_extents: h };
            let spheres = (0..NUM_JOINTS).map(|j| joint_radius(j) - signed_distance(&joints[j], h));
            let capsules = bones().into_iter().flat_map(|b| {
                (0..=2000).map(move |k| {
                    b.radius
                        - signed_distance(
                            &(joints[b.parent]
                                + (k as f64 / 2000.0) * (joints[b.child] - joints[b.parent])),
                            h,
                        )
                })
            });
            let brute = spheres.chain(capsules).fold(0.0, f64::max);
            let depth = hand.deepest_penetration();
            assert!(
                depth >= brute - 1e-7 && depth <= brute + 1e-4,
                "case {case}: {depth} against {brute}"
            );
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
        let place = |joints: &mut [Vector3<f64>; NUM_JOINTS],
                     thumb_gap: f64,
                     index_x: f64,
                     index_gap: f64| {
            joints[FINGERTIPS[0]] = Vector3::new(h[0] + thumb_r + thumb_gap, 0.0, 0.0);
            joints[FINGERTIPS[1]] =
                Vector3::new(index_x * (h[0] + finger_r + index_gap), 0.01, 0.0);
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
        assert!(!off.fingertip_contact()[1]);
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
        let local: [Vector3<f64>; NUM_JOINTS] = std::array::from_fn(|j| {
            Vector3::new(0.05 - 0.004 * j as f64, 0.01 * (j % 5) as f64, 0.035)
        });
        let world = local.map(|p| frame.rotation * p + frame.translation);
        let moved = HandInBox::new(&world, &b);
        let direct = HandInBox { joints: local, half_extents: b.half_extents };
        assert!((moved.deepest_penetration() - direct.deepest_penetration()).abs() < 1e-9);
        assert_eq!(moved.fingertip_contact(), direct.fingertip_contact());
    }
}
