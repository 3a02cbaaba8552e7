//! Moving a grasp from one box to a box of other sizes, for the `resized-boxes` augmentation.
//!
//! A grasp recorded on one object teaches how to hold another only if it is moved onto the other's
//! box plausibly. Hands are raw 114-value vectors in the box frame (origin at the box centre, axes
//! along its edges), and the move has three parts:
//! 1. the whole hand shifts with the face its palm holds: that face moves out or in by the change of
//!    half extent along its normal, and the hand's rotation is kept;
//! 2. it also slides along that face, in the direction its fingers point, by what the training
//!    grasps themselves say about palms on faces of the two lengths ([`FacePlacement`]): where hands
//!    hold a short face and where they hold a long one is a property of the data, learned from it;
//! 3. each finger whose tip touched the source box is curled or opened, at its knuckle and at its
//!    middle joint (the last joint following), about its own bending axis, until its tip and last
//!    pad lie as far from the new box's surface as they lay from the old one's, without entering it
//!    further. A finger wrapped round the edge of a thin box would otherwise float off a thick one
//!    or sink into it, and the model would learn those hands.
//!
//! What this buys, measured apart from any model: for each held-out sequence, 16 hands drawn from
//! the moved training grasps, best-of-16 MPJPE against its frames (what a model that sampled the
//! augmented training set perfectly would get; `examples/augmentation_ceiling.rs`). Each step lowers
//! it, and the three together come within a few mm of the generator's own placement and finger
//! rule on the new box, the best any move could do (figures in docs/accuracy_history.md).

use nalgebra::{Rotation3, Unit, Vector3};

use crate::geometry::{
    axis_angle_to_rotation, rotation_to_axis_angle, signed_distance, transform_hand, HalfExtents,
    RigidTransform,
};
use crate::layout::{hand, FINGER_CHAINS, NUM_JOINTS};

/// Fingers whose tip lies farther than this from the source box (m) did not hold it, and are left.
const CONTACT_REACH: f64 = 0.025;
/// No joint may come nearer the box than it was, or than a finger's radius if it was farther (m).
const FINGER_RADIUS: f64 = 0.008;
/// The last joint turns by this share of the middle joint's angle, as a finger's last two joints do.
const DISTAL_SHARE: f64 = 0.65;
/// Weights of the contact cost: the tip's distance (1), the last pad's, entering the box, and the
/// size of the change (per rad^2: among equal fits, the least curled).
const PAD_WEIGHT: f64 = 0.5;
const PENETRATION_WEIGHT: f64 = 20.0;
const CHANGE_WEIGHT: f64 = 1e-6;
/// A coarse grid of knuckle and middle-joint angles (rad), then a finer one round its best.
const COARSE: (f64, usize) = (0.2, 5);
const FINE: (f64, usize) = (0.05, 4);
/// Bending below this (the sum of the sines of a finger's two bends) leaves the axis undefined.
const MIN_BEND: f64 = 0.2;

/// Row `hand_vec`, held on a box of half extents `from`, moved onto a box of half extents `to`,
/// sliding along the held face as `placement` says.
pub fn move_to_box(
    hand_vec: &[f32],
    from: HalfExtents,
    to: HalfExtents,
    placement: &FacePlacement,
) -> Vec<f32> {
    let grip = Grip::of(hand_vec, from);
    let mut shift = Vector3::zeros();
    shift[grip.held_axis] =
        grip.palm[grip.held_axis].signum() * (to[grip.held_axis] - from[grip.held_axis]);
    let along = grip.finger_axis;
    shift[along] =
        grip.finger_sign * (placement.palm_offset(to[along]) - placement.palm_offset(from[along]));
    let moved = transform_hand(
        &RigidTransform { rotation: Rotation3::identity(), translation: shift },
        hand_vec,
    );
    keep_finger_contact(hand_vec, from, moved, to)
}

/// How a hand sits on a box: the palm centre, the axis of the face it holds, and the box axis its
/// fingers point along on that face (with its sign).
struct Grip {
    palm: Vector3<f64>,
    held_axis: usize,
    finger_axis: usize,
    finger_sign: f64,
}

impl Grip {
    fn of(hand_vec: &[f32], h: HalfExtents) -> Grip {
        let palm = palm_centre(hand_vec);
        let held_axis = held_axis(hand_vec, h);
        // from the wrist to the middle finger's knuckle, across the face
        let mut pointing = joint(hand_vec, 4) - joint(hand_vec, 0);
        pointing[held_axis] = 0.0;
        let finger_axis = (0..3)
            .max_by(|&a, &b| pointing[a].abs().total_cmp(&pointing[b].abs()))
            .expect("three axes");
        Grip {
            palm,
            held_axis,
            finger_axis,
            finger_sign: if pointing[finger_axis] < 0.0 { -1.0 } else { 1.0 },
        }
    }

    /// The palm centre's coordinate along the fingers' direction (m; positive: towards the edge
    /// the fingers point at).
    fn palm_along(&self) -> f64 {
        self.finger_sign * self.palm[self.finger_axis]
    }
}

/// Where along a held face the palm lies, as a function of the face's half length in the fingers'
/// direction: a kernel average over training grasps, tabulated in ln(half length). A grasp moved
/// to a face of another length slides by the difference of this function at the two lengths, and
/// keeps its own offset from it. With grasps that sit wherever on faces of every length, the
/// function is flat and the move leaves the palm where it was.
///
/// Why learned: hands hold a short face near its back edge, so that the fingers reach over the far
/// one, and a long face nearer its middle. A grasp moved rigidly from a long face to a short one has
/// its fingers out past the end of the box (the probe of the module comment gains from the slide).
/// The rule differs between data sets; the data says which.
#[derive(Debug, Clone, PartialEq)]
pub struct FacePlacement {
    /// ln(half length) of the first entry, and the palm offsets (m), PLACEMENT_STEP apart.
    first_ln_half: f64,
    offsets: Vec<f64>,
}

/// Bandwidth of the kernel in ln(half length): faces within about 20 % of each other's length
/// count as alike (0.1 and 0.2 did as well in the probe, 0.4 worse).
const PLACEMENT_BANDWIDTH: f64 = 0.2;
/// Table step in ln(half length), and how far it reaches beyond the training faces (boxes are
/// jittered by 10 % in training; beyond the table the end values hold).
const PLACEMENT_STEP: f64 = 0.01;
const PLACEMENT_MARGIN: f64 = 0.5;

impl FacePlacement {
    /// No slide: palms stay where they were along the face (a single length, or no grasps).
    pub fn flat() -> FacePlacement {
        FacePlacement { first_ln_half: 0.0, offsets: Vec::new() }
    }

    /// Fitted on grasps (raw box-frame hand vectors) and the half extents of the boxes they hold.
    pub fn fit<'a>(grasps: impl IntoIterator<Item = (&'a [f32], HalfExtents)>) -> FacePlacement {
        let points: Vec<(f64, f64)> = grasps
            .into_iter()
            .map(|(hand_vec, h)| {
                let grip = Grip::of(hand_vec, h);
                (h[grip.finger_axis].ln(), grip.palm_along())
            })
            .collect();
        let (lo, hi) = points
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| (lo.min(p.0), hi.max(p.0)));
        if points.is_empty() || hi - lo < PLACEMENT_STEP {
            return FacePlacement::flat();
        }
        let first_ln_half = lo - PLACEMENT_MARGIN;
        let entries = ((hi - lo + 2.0 * PLACEMENT_MARGIN) / PLACEMENT_STEP).ceil() as usize + 1;
        let offsets = (0..entries)
            .map(|i| {
                let at = first_ln_half + i as f64 * PLACEMENT_STEP;
                let z = |ln_half: f64| ((ln_half - at) / PLACEMENT_BANDWIDTH).powi(2);
                // weights relative to the nearest face's, so that they cannot all underflow
                let nearest = points.iter().map(|p| z(p.0)).fold(f64::INFINITY, f64::min);
                let (sum, weight) = points.iter().fold((0.0, 0.0), |(s, w), &(ln_half, along)| {
                    let k = (-0.5 * (z(ln_half) - nearest)).exp();
                    (s + k * along, w + k)
                });
                sum / weight
            })
            .collect();
        FacePlacement { first_ln_half, offsets }
    }

    /// The palm's offset along a face of this half length (m), linearly between table entries.
    pub fn palm_offset(&self, half_length: f64) -> f64 {
        if self.offsets.is_empty() {
            return 0.0;
        }
        let x = ((half_length.max(1e-9).ln() - self.first_ln_half) / PLACEMENT_STEP)
            .clamp(0.0, (self.offsets.len() - 1) as f64);
        let i = (x.floor() as usize).min(self.offsets.len() - 1);
        let j = (i + 1).min(self.offsets.len() - 1);
        let t = x - i as f64;
        self.offsets[i] * (1.0 - t) + self.offsets[j] * t
    }
}

/// The palm centre (wrist and the four finger bases) of a raw hand vector.
fn palm_centre(hand_vec: &[f32]) -> Vector3<f64> {
    const PALM: [usize; 5] = [0, 1, 4, 7, 10];
    PALM.iter().map(|&j| joint(hand_vec, j)).sum::<Vector3<f64>>() / PALM.len() as f64
}

/// The axis of the box face a hand holds: the one its palm faces, the box axis most nearly along
/// the palm's normal (the plane of the wrist and the index and little fingers' knuckles; either
/// hand, either side). Where the palm lies relative to the box is no guide on a thin box: a palm on
/// the 1.4 cm face of the scissors' box sticks out past that face's edges by more than it stands
/// off the face, so every scissors grasp of the README's synthetic sets was taken for one of the
/// thin face's, and moved onto other boxes along the wrong axis (37 mm off at the wrist). A hand
/// whose wrist and knuckles span no plane (no normal) falls back to that rule.
fn held_axis(hand_vec: &[f32], h: HalfExtents) -> usize {
    let wrist = joint(hand_vec, 0);
    let normal = (joint(hand_vec, 1) - wrist).cross(&(joint(hand_vec, 7) - wrist));
    let score: Vector3<f64> = match normal.norm() > 1e-12 {
        true => normal.abs(),
        false => palm_centre(hand_vec).abs().component_div(&Vector3::from(h)),
    };
    score.imax()
}

fn joint(hand_vec: &[f32], j: usize) -> Vector3<f64> {
    let at = hand::JOINTS.start + 3 * j;
    Vector3::new(hand_vec[at] as f64, hand_vec[at + 1] as f64, hand_vec[at + 2] as f64)
}

fn joints(hand_vec: &[f32]) -> [Vector3<f64>; NUM_JOINTS] {
    std::array::from_fn(|j| joint(hand_vec, j))
}

/// Step 2 of the module comment: `moved` is `source` after the rigid shift.
fn keep_finger_contact(
    source: &[f32],
    from: HalfExtents,
    mut moved: Vec<f32>,
    to: HalfExtents,
) -> Vec<f32> {
    let source_joints = joints(source);
    let axes = FINGER_CHAINS.map(|chain| bending_axis(&source_joints, chain));
    let fallback = mean_finger_axis(&axes);
    for (f, chain) in FINGER_CHAINS.iter().enumerate() {
        let is_thumb = f == FINGER_CHAINS.len() - 1;
        let Some(axis) = axes[f].or(if is_thumb { None } else { fallback }) else { continue };
        // the distances to keep: middle joint, last joint (its pad) and tip, to the old box
        let target = [1, 2, 3].map(|k| signed_distance(&source_joints[chain[k]], from));
        if target[2] > CONTACT_REACH {
            continue;
        }
        let chain_now: [Vector3<f64>; 4] = chain.map(|j| joint(&moved, j));
        let (knuckle, middle) = best_curl(&chain_now, axis, to, target);
        if knuckle != 0.0 || middle != 0.0 {
            curl_finger(&mut moved, *chain, axis, [knuckle, middle, DISTAL_SHARE * middle]);
        }
    }
    moved
}

/// The axis a finger bends about (unit, in the hand's frame), from its joints: the sum of the cross
/// products of its successive bones. `None` for a finger held too straight to tell.
fn bending_axis(
    joints: &[Vector3<f64>; NUM_JOINTS],
    chain: [usize; 4],
) -> Option<Unit<Vector3<f64>>> {
    let bones: Vec<Vector3<f64>> = chain.windows(2).map(|w| joints[w[1]] - joints[w[0]]).collect();
    let sum: Vector3<f64> =
        bones.windows(2).map(|b| b[0].cross(&b[1]) / (b[0].norm() * b[1].norm()).max(1e-12)).sum();
    (sum.norm() >= MIN_BEND).then(|| Unit::new_normalize(sum))
}

/// The mean bending axis of the four fingers that have one (they bend about nearly parallel axes),
/// for a finger held straight. The thumb bends about its own axis and gets none.
fn mean_finger_axis(axes: &[Option<Unit<Vector3<f64>>>; 5]) -> Option<Unit<Vector3<f64>>> {
    let sum: Vector3<f64> = axes[..4].iter().flatten().map(|a| a.into_inner()).sum();
    (sum.norm() > 1e-9).then(|| Unit::new_normalize(sum))
}

/// The chain after turning the joints beyond its `k`-th (0: the knuckle) about that joint by `turn`.
fn turned_beyond(chain: &[Vector3<f64>; 4], k: usize, turn: &Rotation3<f64>) -> [Vector3<f64>; 4] {
    let mut points = *chain;
    let pivot = points[k];
    for p in &mut points[k + 1..] {
        *p = pivot + turn * (*p - pivot);
    }
    points
}

/// The chain after turning its knuckle, middle and last joint by `angles` about `axis` (which each
/// turn leaves in place).
fn curled_chain(
    chain: &[Vector3<f64>; 4],
    axis: Unit<Vector3<f64>>,
    angles: [f64; 3],
) -> [Vector3<f64>; 4] {
    (0..3).fold(*chain, |points, k| {
        turned_beyond(&points, k, &Rotation3::from_axis_angle(&axis, angles[k]))
    })
}

/// How far a curled finger is from touching the new box as it touched the old one (m^2).
fn contact_cost(
    points: &[Vector3<f64>; 4],
    to: HalfExtents,
    target: [f64; 3],
    knuckle: f64,
    middle: f64,
) -> f64 {
    let d = [1, 2, 3].map(|k| signed_distance(&points[k], to));
    let entering: f64 =
        (0..3).map(|k| (target[k].min(FINGER_RADIUS) - d[k]).max(0.0).powi(2)).sum();
    (d[2] - target[2]).powi(2)
        + PAD_WEIGHT * (d[1] - target[1]).powi(2)
        + PENETRATION_WEIGHT * entering
        + CHANGE_WEIGHT * (knuckle * knuckle + middle * middle)
}

/// The knuckle and middle-joint angles of least contact cost: a coarse grid round (0, 0), then a
/// fine one round its best. (0, 0), the finger as it was, wins ties. Each grid's turns are made
/// once, and each knuckle turn is shared by its row of middle-joint angles.
fn best_curl(
    chain: &[Vector3<f64>; 4],
    axis: Unit<Vector3<f64>>,
    to: HalfExtents,
    target: [f64; 3],
) -> (f64, f64) {
    let turn = |angle: f64| Rotation3::from_axis_angle(&axis, angle);
    let mut best = (0.0, 0.0, contact_cost(chain, to, target, 0.0, 0.0));
    for (step, half_width) in [COARSE, FINE] {
        let (k0, m0) = (best.0, best.1);
        let n = half_width as i32;
        let middles: Vec<(f64, Rotation3<f64>, Rotation3<f64>)> = (-n..=n)
            .map(|j| m0 + step * j as f64)
            .map(|m| (m, turn(m), turn(DISTAL_SHARE * m)))
            .collect();
        for k in (-n..=n).map(|i| k0 + step * i as f64) {
            let after_knuckle = turned_beyond(chain, 0, &turn(k));
            for (m, middle, distal) in &middles {
                let points = turned_beyond(&turned_beyond(&after_knuckle, 1, middle), 2, distal);
                let c = contact_cost(&points, to, target, k, *m);
                if c < best.2 {
                    best = (k, *m, c);
                }
            }
        }
    }
    (best.0, best.1)
}

/// Turns a finger's three rotating joints by `angles` about `axis` (in the hand's frame): its joints
/// move about their pivots, and the MANO local rotations change with them, so that the 114 values
/// stay one hand. A local rotation turned about a world axis `a` becomes `Rot(G_parent^T a) r`,
/// with `G_parent` the parent's global rotation, which turns about `a` are left unchanged.
fn curl_finger(
    hand_vec: &mut [f32],
    chain: [usize; 4],
    axis: Unit<Vector3<f64>>,
    angles: [f64; 3],
) {
    let chain_points = chain.map(|j| joint(hand_vec, j));
    let curled = curled_chain(&chain_points, axis, angles);
    for (k, &j) in chain.iter().enumerate().skip(1) {
        let at = hand::JOINTS.start + 3 * j;
        (0..3).for_each(|i| hand_vec[at + i] = curled[k][i] as f32);
    }
    let mut parent_global = axis_angle_to_rotation(local_rotation(hand_vec, 0));
    for (k, &j) in chain[..3].iter().enumerate() {
        let local = axis_angle_to_rotation(local_rotation(hand_vec, j));
        let local_axis = Unit::new_normalize(parent_global.inverse() * axis.into_inner());
        let turned = Rotation3::from_axis_angle(&local_axis, angles[k]) * local;
        set_local_rotation(hand_vec, j, rotation_to_axis_angle(&turned));
        parent_global *= local; // the original global: turns about `axis` leave the local axis as is
    }
}

/// The MANO rotation of joint `j` (0: the global rotation; 1..=15: local rotations in joint order).
fn local_rotation(hand_vec: &[f32], j: usize) -> [f32; 3] {
    let at = hand::POSE.start + 3 * j;
    [hand_vec[at], hand_vec[at + 1], hand_vec[at + 2]]
}

fn set_local_rotation(hand_vec: &mut [f32], j: usize, axis_angle: [f32; 3]) {
    let at = hand::POSE.start + 3 * j;
    hand_vec[at..at + 3].copy_from_slice(&axis_angle);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::JOINT_PARENTS;

    /// A right-hand-like rest skeleton (m): fingers along +x from the wrist at the origin, palm
    /// facing -y, thumb on the +z side.
    fn rest_skeleton() -> [Vector3<f64>; NUM_JOINTS] {
        let mut rest = [Vector3::zeros(); NUM_JOINTS];
        let bases = [(0.090, 0.022), (0.092, 0.002), (0.080, -0.034), (0.088, -0.016)]; // index, middle, little, ring
        let lengths = [0.040, 0.025, 0.020, 0.020];
        for (f, &(x, z)) in bases.iter().enumerate() {
            let chain = FINGER_CHAINS[f];
            let mut p = Vector3::new(x, 0.0, z);
            rest[chain[0]] = p;
            for (k, &j) in chain[1..].iter().enumerate() {
                p += Vector3::new(lengths[k], 0.0, 0.0);
                rest[j] = p;
            }
        }
        let thumb = FINGER_CHAINS[4];
        let dir = Vector3::new(1.0, -0.3, 1.0).normalize();
        let mut p = Vector3::new(0.025, -0.010, 0.025);
        rest[thumb[0]] = p;
        for (k, &j) in thumb[1..].iter().enumerate() {
            p += dir * [0.035, 0.030, 0.025][k];
            rest[j] = p;
        }
        rest
    }

    /// The 63 joint values by forward kinematics of the 48 pose values (MANO's scheme: each joint's
    /// global rotation is its parent's times its own, and turns the bones below it), wrist at `wrist`.
    fn forward_kinematics(pose: &[f32], wrist: Vector3<f64>) -> [Vector3<f64>; NUM_JOINTS] {
        let rest = rest_skeleton();
        let mut global = [Rotation3::identity(); NUM_JOINTS];
        let mut p = [Vector3::zeros(); NUM_JOINTS];
        p[0] = wrist;
        global[0] = axis_angle_to_rotation(local_rotation(pose, 0));
        for j in 1..NUM_JOINTS {
            let parent = JOINT_PARENTS[j].expect("not the wrist");
            p[j] = p[parent] + global[parent] * (rest[j] - rest[parent]);
            global[j] = if j <= 15 {
                global[parent] * axis_angle_to_rotation(local_rotation(pose, j))
            } else {
                global[parent]
            };
        }
        p
    }

    /// A hand vector whose fingers bend by `curl` at each joint (about -z: towards the palm), its
    /// wrist at `wrist`, its joints from the pose by forward kinematics.
    fn curled_hand(curl: f32, wrist: Vector3<f64>) -> Vec<f32> {
        let mut v = vec![0f32; hand::DIM];
        for j in 1..=15 {
            let bend = if j >= 13 { [0.0, -0.5 * curl, -0.5 * curl] } else { [0.0, 0.0, -curl] };
            set_local_rotation(&mut v, j, bend);
        }
        let joints = forward_kinematics(&v, wrist);
        write_joints(&mut v, &joints);
        v
    }

    fn write_joints(v: &mut [f32], joints: &[Vector3<f64>; NUM_JOINTS]) {
        for (j, p) in joints.iter().enumerate() {
            (0..3).for_each(|i| v[hand::JOINTS.start + 3 * j + i] = p[i] as f32);
        }
    }

    /// A hand lying on the +y face of a box, its fingers wrapped over the +x edge, their tips 2 to
    /// 14 mm off the +x face; and the box's half extents.
    fn hand_on_box() -> (Vec<f32>, HalfExtents) {
        (curled_hand(0.8, Vector3::new(-0.06, 0.05, 0.0)), [0.030, 0.040, 0.05])
    }

    #[test]
    fn the_signed_distance_is_negative_inside_and_euclidean_outside() {
        let h = [0.1, 0.2, 0.3];
        assert!((signed_distance(&Vector3::zeros(), h) + 0.1).abs() < 1e-12);
        assert!(signed_distance(&Vector3::new(0.1, 0.0, 0.0), h).abs() < 1e-12);
        assert!((signed_distance(&Vector3::new(0.13, 0.24, 0.0), h) - 0.05).abs() < 1e-12);
    }

    #[test]
    fn the_test_hand_is_consistent_and_holds_the_plus_y_face() {
        let (hand, h) = hand_on_box();
        assert_eq!(held_axis(&hand, h), 1);
        let tips = FINGER_CHAINS.map(|c| signed_distance(&joint(&hand, c[3]), h));
        assert!(
            tips[..4].iter().all(|&d| (0.0..0.015).contains(&d)),
            "every fingertip near the box: {tips:?}"
        );
    }

    #[test]
    fn the_held_face_is_the_one_the_palm_faces_even_on_a_thin_box() {
        // the same hand on a box only 14 mm long under the fingers: its palm centre sticks out past
        // that box's +x end (12 mm out of 7) further, relative to the box, than above its +y face
        let (hand, h) = hand_on_box();
        let thin = [0.007, h[1], h[2]];
        assert!(palm_centre(&hand)[0] / thin[0] > palm_centre(&hand)[1] / thin[1]);
        // onto a box as thick under the palm: nothing to shift along the palm's normal, and no
        // slide (flat placement), so the wrist stays where it is; taken for the x face's, the hand
        // would move 23 mm along x
        let moved = move_to_box(&hand, thin, h, &FacePlacement::flat());
        assert!(
            (joint(&moved, 0) - joint(&hand, 0)).norm() < 1e-6,
            "wrist moved to {:?}",
            joint(&moved, 0)
        );
    }

    #[test]
    fn a_hand_moved_onto_its_own_box_is_unchanged() {
        let (hand, h) = hand_on_box();
        assert_eq!(move_to_box(&hand, h, h, &FacePlacement::flat()), hand);
    }

    #[test]
    fn fingers_keep_their_distance_to_a_longer_box_and_the_hand_stays_one_hand() {
        let (hand, h) = hand_on_box();
        // 1 cm longer under the fingers (they would sink into it), 5 mm thicker under the palm
        let to = [h[0] + 0.01, h[1] + 0.005, h[2]];
        let rigid = transform_hand(
            &RigidTransform {
                rotation: Rotation3::identity(),
                translation: Vector3::new(0.0, 0.005, 0.0),
            },
            &hand,
        );
        let moved = move_to_box(&hand, h, to, &FacePlacement::flat());
        assert_ne!(moved, rigid);
        for (f, chain) in FINGER_CHAINS.iter().enumerate() {
            let before = signed_distance(&joint(&hand, chain[3]), h);
            if before > CONTACT_REACH {
                continue; // a thumb off the box
            }
            let shifted = signed_distance(&joint(&rigid, chain[3]), to);
            let after = signed_distance(&joint(&moved, chain[3]), to);
            assert!(
                (after - before).abs() < 0.002,
                "finger {f}: tip {before:.4} from the old box, {after:.4} from the new"
            );
            if f < 4 {
                assert!(
                    (shifted - before).abs() > 0.005,
                    "finger {f}: the rigid shift alone already fits ({shifted:.4})"
                );
            }
        }
        // the palm moved with the face, the wrist's rotation and MANO translation with it
        assert!((joint(&moved, 0) - joint(&hand, 0) - Vector3::new(0.0, 0.005, 0.0)).norm() < 1e-6);
        assert_eq!(moved[hand::GLOBAL_ROT.range()], hand[hand::GLOBAL_ROT.range()]);
        // joints and pose still agree: forward kinematics of the new pose gives the new joints
        let recomputed = forward_kinematics(&moved, joint(&moved, 0));
        for (j, p) in recomputed.iter().enumerate() {
            assert!(
                (p - joint(&moved, j)).norm() < 1e-5,
                "joint {j}: {p:?} by kinematics, {:?} stored",
                joint(&moved, j)
            );
        }
    }

    /// A hand like [`hand_on_box`]'s on the +y face of a box `half_x` long in the fingers' direction
    /// (+x), its palm centre at `palm_x`.
    fn hand_with_palm_at(palm_x: f64, half_x: f64) -> (Vec<f32>, HalfExtents) {
        let offset = palm_centre(&curled_hand(0.8, Vector3::zeros()))[0];
        (curled_hand(0.8, Vector3::new(palm_x - offset, 0.05, 0.0)), [half_x, 0.040, 0.05])
    }

    #[test]
    fn placement_learns_where_palms_hold_short_and_long_faces() {
        // short faces held 2 cm behind the middle, long ones 1 cm in front of it, +-2 mm
        let grasps: Vec<(Vec<f32>, HalfExtents)> = [
            (0.030, -0.022),
            (0.030, -0.018),
            (0.034, -0.020),
            (0.10, 0.012),
            (0.11, 0.008),
            (0.12, 0.010),
        ]
        .into_iter()
        .map(|(half_x, palm_x)| hand_with_palm_at(palm_x, half_x))
        .collect();
        for (hand_vec, h) in &grasps {
            let grip = Grip::of(hand_vec, *h);
            assert_eq!(
                (grip.held_axis, grip.finger_axis, grip.finger_sign),
                (1, 0, 1.0),
                "the test hands hold +y, fingers along +x"
            );
        }
        let placement = FacePlacement::fit(grasps.iter().map(|(v, h)| (v.as_slice(), *h)));
        assert!(
            (placement.palm_offset(0.031) + 0.020).abs() < 0.002,
            "short face: {}",
            placement.palm_offset(0.031)
        );
        assert!(
            (placement.palm_offset(0.11) - 0.010).abs() < 0.002,
            "long face: {}",
            placement.palm_offset(0.11)
        );
        // beyond the faces seen, the nearest ones' placement holds
        assert!((placement.palm_offset(0.5) - placement.palm_offset(0.12)).abs() < 0.001);
        // a grasp of a short face, moved to a long one, slides forward by the difference, keeping
        // its own 2 mm behind the short faces' average
        let (hand_vec, h) = &grasps[0];
        let to = [0.11, h[1], h[2]];
        let moved = move_to_box(hand_vec, *h, to, &placement);
        let slide = joint(&moved, 0)[0] - joint(hand_vec, 0)[0];
        let expected = placement.palm_offset(0.11) - placement.palm_offset(0.030);
        assert!(
            (slide - expected).abs() < 1e-6 && slide > 0.025,
            "slid {slide:.4} m, expected {expected:.4}"
        );
        assert!(
            (palm_centre(&moved)[0] - (0.010 - 0.002)).abs() < 0.003,
            "palm at {:.4}",
            palm_centre(&moved)[0]
        );
    }

    #[test]
    fn palms_placed_alike_on_every_face_length_do_not_slide() {
        let grasps: Vec<(Vec<f32>, HalfExtents)> = [0.03, 0.05, 0.08, 0.12]
            .into_iter()
            .map(|half_x| hand_with_palm_at(-0.004, half_x))
            .collect();
        let placement = FacePlacement::fit(grasps.iter().map(|(v, h)| (v.as_slice(), *h)));
        let (hand_vec, h) = &grasps[0];
        let to = [0.12, h[1], h[2]];
        let slid = move_to_box(hand_vec, *h, to, &placement);
        let kept = move_to_box(hand_vec, *h, to, &FacePlacement::flat());
        assert!((joint(&slid, 0) - joint(&kept, 0)).norm() < 1e-9);
        // nothing to learn from: no grasps, or faces of one length
        assert_eq!(FacePlacement::fit(std::iter::empty()), FacePlacement::flat());
        assert_eq!(
            FacePlacement::fit(grasps[..1].iter().map(|(v, h)| (v.as_slice(), *h))),
            FacePlacement::flat()
        );
    }

    #[test]
    fn a_finger_far_from_the_box_is_left_as_it_was() {
        let (hand, h) = hand_on_box();
        let small = [0.005; 3]; // every fingertip more than 25 mm from it
        assert!(FINGER_CHAINS
            .iter()
            .all(|c| signed_distance(&joint(&hand, c[3]), small) > CONTACT_REACH));
        assert_eq!(keep_finger_contact(&hand, small, hand.clone(), h), hand);
        let _ = h;
    }
}
