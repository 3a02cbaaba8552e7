//! geometry_msgs: points, poses and transforms.

use serde::{Deserialize, Serialize};

use super::{fixed_array, Header};

/// geometry_msgs/Point.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Point {
    pub fn from_f32(p: [f32; 3]) -> Self {
        Self { x: p[0] as f64, y: p[1] as f64, z: p[2] as f64 }
    }
    pub fn to_array(self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }
}

/// geometry_msgs/Vector3.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

impl Vector3 {
    pub fn to_array(self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }
}

/// geometry_msgs/Quaternion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Quaternion {
    pub const IDENTITY: Quaternion = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 };

    /// The components in (x, y, z, w) order, as [`crate::geometry`] takes them.
    pub fn to_xyzw(self) -> [f64; 4] {
        [self.x, self.y, self.z, self.w]
    }
}

impl Default for Quaternion {
    fn default() -> Self {
        Self::IDENTITY
    }
}

/// geometry_msgs/Pose.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// geometry_msgs/PoseStamped (input, `object/pose`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}

/// Number of values of a 6 x 6 covariance (row-major, x y z then rotations about X, Y, Z).
pub const COVARIANCE_LEN: usize = 36;

/// geometry_msgs/PoseWithCovariance.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PoseWithCovariance {
    pub pose: Pose,
    #[serde(with = "fixed_array")]
    pub covariance: [f64; COVARIANCE_LEN],
}

impl Default for PoseWithCovariance {
    fn default() -> Self {
        Self { pose: Pose::default(), covariance: [0.0; COVARIANCE_LEN] }
    }
}

/// geometry_msgs/PoseArray (output, `grasp/gripper_poses`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseArray {
    pub header: Header,
    pub poses: Vec<Pose>,
}

/// geometry_msgs/Transform: maps coordinates of the child frame into the parent frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// geometry_msgs/TransformStamped: `header.frame_id` is the parent frame.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

#[cfg(test)]
mod tests {
    use super::super::cdr_test::{back, f64_at, payload, string_at, u32_at};
    use super::super::Time;
    use super::*;

    fn pose(k: f64) -> Pose {
        Pose {
            position: Point { x: k, y: k + 0.5, z: -k },
            orientation: Quaternion { x: 0.5, y: -0.5, z: 0.5, w: k },
        }
    }

    #[test]
    fn pose_with_covariance_is_a_pose_then_36_doubles_without_a_length() {
        let mut p = PoseWithCovariance { pose: pose(2.0), ..Default::default() };
        p.covariance.iter_mut().enumerate().for_each(|(i, c)| *c = i as f64 * 0.25);
        let bytes = payload(&p);
        // Pose = 7 doubles = 56 bytes, then float64[36] = 288
        assert_eq!(bytes.len(), 56 + 288);
        assert_eq!(f64_at(&bytes, 48), 2.0); // orientation.w
        assert_eq!(f64_at(&bytes, 56 + 8 * 35), 35.0 * 0.25);
        assert_eq!(back::<PoseWithCovariance>(&bytes), p);
    }

    #[test]
    fn pose_array_counts_its_poses() {
        let a = PoseArray {
            header: Header { stamp: Time::new(1, 2), frame_id: "f".into() },
            poses: vec![pose(1.0), pose(3.0)],
        };
        let bytes = payload(&a);
        // stamp 8 | frame_id 4 + "f\0" 2 = 14 -> 16 | count 4 = 20 -> 24 (doubles) | 2 x 56
        assert_eq!(u32_at(&bytes, 16), 2);
        assert_eq!(bytes.len(), 24 + 2 * 56);
        assert_eq!(f64_at(&bytes, 24 + 56), 3.0);
        assert_eq!(back::<PoseArray>(&bytes), a);
    }

    #[test]
    fn transform_stamped_has_the_parent_in_the_header_then_the_child() {
        let t = TransformStamped {
            header: Header { stamp: Time::new(7, 8), frame_id: "base_link".into() },
            child_frame_id: "camera".into(),
            transform: Transform {
                translation: Vector3 { x: 0.1, y: 0.2, z: 0.3 },
                rotation: Quaternion::IDENTITY,
            },
        };
        let bytes = payload(&t);
        // stamp 8 | "base_link" 4 + 10 = 22 -> 24 | "camera" 4 + 7 = 35 -> 40 | 3 + 4 doubles
        assert_eq!(string_at(&bytes, 8), "base_link");
        assert_eq!(string_at(&bytes, 24), "camera");
        assert_eq!(f64_at(&bytes, 40), 0.1);
        assert_eq!(f64_at(&bytes, 40 + 48), 1.0); // rotation.w
        assert_eq!(bytes.len(), 40 + 56);
        assert_eq!(back::<TransformStamped>(&bytes), t);
    }
}
