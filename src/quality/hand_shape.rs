//! The hand as solids: 21 joint spheres and 20 bone capsules, and the measures of its shape that
//! the anatomical check compares with the training hands (bone lengths, joint flexions).
//!
//! Radii are half the finger breadths of hand surveys, the 50th percentiles of men and of women
//! averaged: Pheasant & Haslegrave, *Bodyspace* (3rd ed., 2006), hand dimensions of British adults
//! aged 19 to 65 (rounded figures): index finger breadth at the proximal interphalangeal (PIP) joint
//! about 21 mm (men) and 18 mm (women), at the distal interphalangeal (DIP) joint about 18 and 16 mm,
//! thumb breadth at its interphalangeal joint about 22 and 19 mm. Hence
//! - [`PROXIMAL_RADIUS`] 9.75 mm: the knuckles (MCP), the PIP joints, the wrist and the thumb's base;
//! - [`DISTAL_RADIUS`] 8.5 mm: the DIP joints and the four finger tips;
//! - [`THUMB_RADIUS`] 10.25 mm: the thumb's MCP, its interphalangeal joint and its tip.
//!
//! The surveys give the index finger only; the middle, ring and little fingers take its figures
//! (the little finger is a little thinner, so it is modelled slightly too thick: its penetration is
//! overstated, never hidden). A bone is a capsule as thick as the thinner of its two joints, so the
//! solid never bulges past a joint. The palm is the five bones from the wrist to the knuckles, rods
//! as thick as a proximal phalanx: thinner than a real palm, so palm contact is under-counted rather
//! than invented. Radii do not scale with the hand's size.

use nalgebra::Vector3;

use crate::layout::{FINGER_CHAINS, JOINT_PARENTS, NUM_JOINTS};

/// Radius (m) of the knuckles, PIP joints, wrist and thumb base (half of about 19.5 mm).
pub const PROXIMAL_RADIUS: f64 = 0.00975;
/// Radius (m) of the DIP joints and the finger tips (half of about 17 mm).
pub const DISTAL_RADIUS: f64 = 0.0085;
/// Radius (m) of the thumb's MCP and interphalangeal joints and its tip (half of about 20.5 mm).
pub const THUMB_RADIUS: f64 = 0.01025;

/// Number of bones (each joint but the wrist ends one).
pub const NUM_BONES: usize = NUM_JOINTS - 1;
/// Number of flexion angles: three per finger, at its three rotating joints.
pub const NUM_FLEXIONS: usize = 15;

/// Fingertip joints in the order thumb, index, middle, ring, little (that of
/// `GraspQuality.fingertip_contact`).
pub const FINGERTIPS: [usize; 5] = [16, 17, 18, 19, 20];
/// The four finger knuckles (index, middle, little, ring MCP joints).
pub const KNUCKLES: [usize; 4] = [1, 4, 7, 10];

/// Radius (m) of joint `j`'s sphere (HO-3D order).
pub const fn joint_radius(j: usize) -> f64 {
    match j {
        14..=16 => THUMB_RADIUS,
        3 | 6 | 9 | 12 | 17..=20 => DISTAL_RADIUS,
        _ => PROXIMAL_RADIUS,
    }
}

/// One bone: the joints at its ends and its capsule's radius.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bone {
    pub parent: usize,
    pub child: usize,
    pub radius: f64,
}

/// The 20 bones, ordered by child joint (the bone ending at joint `j` is number `j - 1`).
pub fn bones() -> [Bone; NUM_BONES] {
    std::array::from_fn(|b| {
        let child = b + 1;
        let parent = JOINT_PARENTS[child].expect("every joint but the wrist has a parent");
        Bone { parent, child, radius: joint_radius(parent).min(joint_radius(child)) }
    })
}

/// Joints as f64 vectors.
pub fn joint_vectors(joints: &[[f32; 3]; NUM_JOINTS]) -> [Vector3<f64>; NUM_JOINTS] {
    joints.map(|p| Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64))
}

/// The palm centre: the mean of the wrist and the four finger knuckles.
pub fn palm_centre(joints: &[Vector3<f64>; NUM_JOINTS]) -> Vector3<f64> {
    (joints[0] + KNUCKLES.iter().map(|&k| joints[k]).sum::<Vector3<f64>>()) / 5.0
}

/// The 20 bone lengths (m), in [`bones`] order.
pub fn bone_lengths(joints: &[Vector3<f64>; NUM_JOINTS]) -> [f64; NUM_BONES] {
    bones().map(|b| (joints[b.child] - joints[b.parent]).norm())
}

/// The 15 flexion angles (degrees): for each finger of [`FINGER_CHAINS`] (index, middle, little,
/// ring, thumb), at each of its three rotating joints, the angle between the bone into the joint
/// and the bone out of it (0: straight). For the four fingers the angle is signed, positive when
/// the finger bends towards the palm, negative when it bends back: the sign is that of
/// `(bone_in x bone_out) . lateral`, with `lateral` the palm's axis from the little finger's
/// knuckle to the index finger's (a right hand curling its fingers turns them about it). The
/// thumb's angles are unsigned: it bends about no axis of the palm.
pub fn flexion_angles(joints: &[Vector3<f64>; NUM_JOINTS]) -> [f64; NUM_FLEXIONS] {
    let lateral = joints[1] - joints[7];
    let mut out = [0.0; NUM_FLEXIONS];
    for (f, chain) in FINGER_CHAINS.iter().enumerate() {
        let thumb = f == FINGER_CHAINS.len() - 1;
        let path = [0, chain[0], chain[1], chain[2], chain[3]];
        for k in 0..3 {
            let into = joints[path[k + 1]] - joints[path[k]];
            let out_of = joints[path[k + 2]] - joints[path[k + 1]];
            let angle = into.angle(&out_of).to_degrees();
            let bent_back = !thumb && into.cross(&out_of).dot(&lateral) < 0.0;
            out[3 * f + k] = if bent_back { -angle } else { angle };
        }
    }
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    #[test]
    fn bones_follow_the_skeleton_and_never_bulge_past_a_joint() {
        let bones = bones();
        assert_eq!(bones.len(), crate::layout::skeleton_edges().count());
        for (b, bone) in bones.iter().enumerate() {
            assert_eq!(bone.child, b + 1);
            assert_eq!(Some(bone.parent), JOINT_PARENTS[bone.child]);
            assert!(
                bone.radius <= joint_radius(bone.parent) && bone.radius <= joint_radius(bone.child)
            );
        }
        // finger tips are distal joints, the thumb's the thickest
        assert_eq!(joint_radius(17), DISTAL_RADIUS);
        assert_eq!(joint_radius(16), THUMB_RADIUS);
        assert_eq!(
            FINGERTIPS.map(|t| crate::layout::JOINT_NAMES[t]),
            ["thumb_tip", "index_tip", "middle_tip", "ring_tip", "little_tip"]
        );
    }

    /// A flat right hand: fingers along -x from knuckles at x = 0, the index knuckle at +z, the
    /// palm facing -y; `bend` curls every finger joint towards the palm by that angle (rad).
    pub(crate) fn flat_hand(bend: f64) -> [Vector3<f64>; NUM_JOINTS] {
        let mut j = [Vector3::zeros(); NUM_JOINTS];
        j[0] = Vector3::new(0.09, 0.0, 0.0);
        for (f, chain) in FINGER_CHAINS.iter().enumerate() {
            let z = [0.03, 0.01, -0.03, -0.01, 0.05][f];
            j[chain[0]] = Vector3::new(0.0, 0.0, z);
            let mut dir = Vector3::new(-1.0, 0.0, 0.0);
            for k in 1..4 {
                // a turn about +z, the lateral axis, takes -x towards -y, the palm's side
                let (s, c) = (bend.sin(), bend.cos());
                dir = Vector3::new(dir.x * c - dir.y * s, dir.x * s + dir.y * c, dir.z);
                j[chain[k]] = j[chain[k - 1]] + 0.025 * dir;
            }
        }
        j
    }

    #[test]
    fn flexion_is_zero_for_a_straight_hand_and_signed_by_the_bend() {
        let straight = flat_hand(0.0);
        let angles = flexion_angles(&straight);
        // the knuckle angle of a straight finger is that between the metacarpal and the finger
        for f in 0..4 {
            assert!(angles[3 * f + 1].abs() < 1e-9 && angles[3 * f + 2].abs() < 1e-9, "{angles:?}");
        }
        let curled = flexion_angles(&flat_hand(0.3));
        let back = flexion_angles(&flat_hand(-0.3));
        for f in 0..4 {
            for k in 1..3 {
                assert!((curled[3 * f + k] - 0.3f64.to_degrees()).abs() < 1e-6, "{curled:?}");
                assert!((back[3 * f + k] + 0.3f64.to_degrees()).abs() < 1e-6, "{back:?}");
            }
        }
        // the thumb's are unsigned
        assert!(back[13] > 0.0 && back[14] > 0.0);
        assert!(bone_lengths(&straight)[2..].iter().step_by(3).all(|&l| (l - 0.025).abs() < 1e-12));
    }
}
