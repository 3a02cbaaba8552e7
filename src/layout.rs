//! The feature layouts, defined once: the 114-value hand vector and the 30-value object condition.
//!
//! Every other module slices features through these constants, so a change of layout is a change here
//! alone. Group order and sizes follow the dissertation's model, so its checkpoints load unchanged.

use std::ops::Range;

/// Number of hand joints, in HO-3D order (see [`JOINT_NAMES`]).
pub const NUM_JOINTS: usize = 21;
/// Number of MANO pose values: 3 global axis-angle + 15 local joints x 3.
pub const MANO_POSE_DIM: usize = 48;
/// Number of MANO shape values (betas).
pub const MANO_BETAS_DIM: usize = 10;
/// Number of box corners.
pub const NUM_CORNERS: usize = 8;

/// One named, contiguous group of a feature vector. Each group is standardised on its own.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FeatureGroup {
    pub name: &'static str,
    pub start: usize,
    pub len: usize,
}

impl FeatureGroup {
    pub const fn range(&self) -> Range<usize> {
        self.start..self.start + self.len
    }
    pub const fn end(&self) -> usize {
        self.start + self.len
    }
}

/// Hand vector: handPose 48 | handTrans 3 | handJoints3D 63.
pub mod hand {
    use super::FeatureGroup;
    pub const POSE: FeatureGroup = FeatureGroup { name: "hand_pose", start: 0, len: 48 };
    pub const TRANS: FeatureGroup = FeatureGroup { name: "hand_trans", start: 48, len: 3 };
    pub const JOINTS: FeatureGroup = FeatureGroup { name: "hand_joints", start: 51, len: 63 };
    pub const GROUPS: [FeatureGroup; 3] = [POSE, TRANS, JOINTS];
    pub const DIM: usize = 114;
    /// The first 3 pose values are the global rotation; the remaining 45 are local joint rotations.
    pub const GLOBAL_ROT: FeatureGroup = FeatureGroup { name: "hand_global_rot", start: 0, len: 3 };
    pub const LOCAL_ROT: FeatureGroup = FeatureGroup { name: "hand_local_rot", start: 3, len: 45 };
}

/// Object condition: objTrans 3 | objRot 3 | objCorners3D 24.
pub mod condition {
    use super::FeatureGroup;
    pub const TRANS: FeatureGroup = FeatureGroup { name: "obj_trans", start: 0, len: 3 };
    pub const ROT: FeatureGroup = FeatureGroup { name: "obj_rot", start: 3, len: 3 };
    pub const CORNERS: FeatureGroup = FeatureGroup { name: "obj_corners", start: 6, len: 24 };
    pub const GROUPS: [FeatureGroup; 3] = [TRANS, ROT, CORNERS];
    pub const DIM: usize = 30;
}

/// Joint names in HO-3D order: 0 wrist; index 1-2-3, tip 17; middle 4-5-6, tip 18; little 7-8-9,
/// tip 20; ring 10-11-12, tip 19; thumb 13-14-15, tip 16.
pub const JOINT_NAMES: [&str; NUM_JOINTS] = [
    "wrist",
    "index1",
    "index2",
    "index3",
    "middle1",
    "middle2",
    "middle3",
    "little1",
    "little2",
    "little3",
    "ring1",
    "ring2",
    "ring3",
    "thumb1",
    "thumb2",
    "thumb3",
    "thumb_tip",
    "index_tip",
    "middle_tip",
    "ring_tip",
    "little_tip",
];

/// Parent of each joint in the kinematic tree (the wrist has none).
pub const JOINT_PARENTS: [Option<usize>; NUM_JOINTS] = [
    None,
    Some(0),
    Some(1),
    Some(2), // index
    Some(0),
    Some(4),
    Some(5), // middle
    Some(0),
    Some(7),
    Some(8), // little
    Some(0),
    Some(10),
    Some(11), // ring
    Some(0),
    Some(13),
    Some(14), // thumb
    Some(15),
    Some(3),
    Some(6),
    Some(12),
    Some(9), // tips: thumb, index, middle, ring, little
];

/// Each finger's joints from its knuckle out: its three rotating joints (whose MANO local rotations
/// are pose entries 1..=15, in joint order) and its tip. Index, middle, little, ring, thumb.
pub const FINGER_CHAINS: [[usize; 4]; 5] =
    [[1, 2, 3, 17], [4, 5, 6, 18], [7, 8, 9, 20], [10, 11, 12, 19], [13, 14, 15, 16]];

/// The 20 bones of the skeleton as (parent, child) pairs, for drawing.
pub fn skeleton_edges() -> impl Iterator<Item = (usize, usize)> {
    JOINT_PARENTS.iter().enumerate().filter_map(|(child, parent)| parent.map(|p| (p, child)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn groups_tile_their_vectors() {
        for (groups, dim) in [(hand::GROUPS, hand::DIM), (condition::GROUPS, condition::DIM)] {
            let mut next = 0;
            for g in groups {
                assert_eq!(g.start, next, "{} does not follow its predecessor", g.name);
                next = g.end();
            }
            assert_eq!(next, dim);
        }
        assert_eq!(hand::JOINTS.len, NUM_JOINTS * 3);
        assert_eq!(condition::CORNERS.len, NUM_CORNERS * 3);
    }

    #[test]
    fn finger_chains_run_from_the_wrist_to_the_tips() {
        for chain in FINGER_CHAINS {
            assert_eq!(JOINT_PARENTS[chain[0]], Some(0));
            for w in chain.windows(2) {
                assert_eq!(
                    JOINT_PARENTS[w[1]],
                    Some(w[0]),
                    "{} is not the parent of {}",
                    JOINT_NAMES[w[0]],
                    JOINT_NAMES[w[1]]
                );
            }
            assert!(JOINT_NAMES[chain[3]].ends_with("_tip"));
        }
    }

    #[test]
    fn skeleton_is_a_tree_rooted_at_the_wrist() {
        assert_eq!(skeleton_edges().count(), NUM_JOINTS - 1);
        for (p, c) in skeleton_edges() {
            assert!(p != c);
            // every chain reaches the wrist
            let mut j = c;
            let mut steps = 0;
            while let Some(parent) = JOINT_PARENTS[j] {
                j = parent;
                steps += 1;
                assert!(steps < NUM_JOINTS);
            }
            assert_eq!(j, 0, "joint {} is not connected to the wrist", p);
        }
    }
}
