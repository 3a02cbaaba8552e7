//! grasp_pose_msgs (`msg/` of this repository): the node's own inputs, answers and service.

use serde::{Deserialize, Serialize};

use super::{fixed_array, Detection3DArray, Header, Point, Pose, Vector3};
use crate::layout::{MANO_BETAS_DIM, MANO_POSE_DIM, NUM_CORNERS, NUM_JOINTS};

/// grasp_pose_msgs/ObjectBox (input, `object/box`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ObjectBox {
    pub header: Header,
    pub object_name: String,
    pub corners: [Point; NUM_CORNERS],
}

/// grasp_pose_msgs/HandGrasp.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HandGrasp {
    pub joints: [Point; NUM_JOINTS],
    #[serde(with = "fixed_array")]
    pub mano_pose: [f32; MANO_POSE_DIM],
    pub mano_trans: Vector3,
    pub mano_betas: [f32; MANO_BETAS_DIM],
    pub sample_index: u32,
    /// In [0, 1]; -1 when the model has no quality calibration.
    pub score: f32,
    pub quality: GraspQuality,
    pub gripper: GripperGrasp,
}

/// grasp_pose_msgs/HandGraspArray (output, `grasp/hands`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct HandGraspArray {
    pub header: Header,
    /// Empty for an ObjectBox + PoseStamped pair.
    pub detection_id: String,
    pub object_name: String,
    pub model_id: String,
    pub grasps: Vec<HandGrasp>,
    /// How many grasps were asked for.
    pub requested: u32,
    /// Why fewer than `requested` are published (empty when all are).
    pub message: String,
}

/// grasp_pose_msgs/GraspQuality.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct GraspQuality {
    pub penetration_depth: f32,
    /// Thumb, index, middle, ring, little (the .msg's bool[5]).
    pub fingertip_contact: [bool; 5],
    pub thumb_opposed: bool,
    /// [`GraspQuality::ANATOMICAL_UNKNOWN`], `_PLAUSIBLE` or `_IMPLAUSIBLE`.
    pub anatomical: u8,
}

impl GraspQuality {
    pub const ANATOMICAL_UNKNOWN: u8 = 0;
    pub const ANATOMICAL_PLAUSIBLE: u8 = 1;
    pub const ANATOMICAL_IMPLAUSIBLE: u8 = 2;
}

/// grasp_pose_msgs/GripperGrasp.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct GripperGrasp {
    pub pose: Pose,
    pub pregrasp_pose: Pose,
    pub approach: Vector3,
    pub width: f64,
    /// [`GripperGrasp::PINCH`] or [`GripperGrasp::POWER`].
    pub mode: u8,
    pub feasible: bool,
}

impl GripperGrasp {
    pub const PINCH: u8 = 0;
    pub const POWER: u8 = 1;
}

/// grasp_pose_msgs/DetectionGrasps (output, `grasp/detection_grasps`, and the service's answer).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DetectionGrasps {
    pub header: Header,
    pub model_id: String,
    pub objects: Vec<HandGraspArray>,
    pub skipped: u32,
}

/// grasp_pose_msgs/srv/GenerateGrasps, request.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct GenerateGraspsRequest {
    pub detections: Detection3DArray,
    /// 0: the node's num_samples parameter.
    pub num_samples: u32,
    pub use_seed: bool,
    pub seed: u64,
    /// Empty: the node's target_frame parameter.
    pub target_frame: String,
    /// A zero vector: the node's approach_direction parameter.
    pub approach_direction: Vector3,
    pub approach_max_angle: f64,
}

/// grasp_pose_msgs/srv/GenerateGrasps, response.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct GenerateGraspsResponse {
    pub success: bool,
    pub message: String,
    pub grasps: DetectionGrasps,
}

// ros2-client serves and calls services of `Message` types only.
impl ros2_client::Message for GenerateGraspsRequest {}
impl ros2_client::Message for GenerateGraspsResponse {}

#[cfg(test)]
mod tests {
    use super::super::cdr_test::{back, f64_at, payload, string_at, u32_at};
    use super::super::{BoundingBox3D, Detection3D, Quaternion, Time};
    use super::*;
    use rustdds::serialization::deserialize_from_cdr_with_rep_id;
    use rustdds::RepresentationIdentifier;

    fn sample_grasp() -> HandGrasp {
        HandGrasp {
            joints: std::array::from_fn(|j| Point { x: j as f64, y: -(j as f64), z: 0.5 }),
            mano_pose: std::array::from_fn(|i| i as f32 * 0.01),
            mano_trans: Vector3 { x: 0.1, y: 0.2, z: -0.6 },
            mano_betas: std::array::from_fn(|i| i as f32),
            sample_index: 7,
            score: 0.625,
            quality: GraspQuality {
                penetration_depth: 0.002,
                fingertip_contact: [true, true, false, false, true],
                thumb_opposed: true,
                anatomical: GraspQuality::ANATOMICAL_PLAUSIBLE,
            },
            gripper: gripper(0.05),
        }
    }

    #[test]
    fn hand_grasp_has_the_cdr_size_of_its_definition() {
        // Point[21] = 504 bytes, float32[48] = 192, Vector3 = 24, float32[10] = 40, uint32 = 4:
        // 764, no length prefixes and no padding; score 4 = 768; GraspQuality 4 + 5 + 1 + 1 = 779;
        // GripperGrasp (8-aligned, it starts with doubles) 784 + 146 = 930.
        let bytes = payload(&sample_grasp());
        assert_eq!(bytes.len(), 930);
        assert_eq!(f32::from_le_bytes(bytes[764..768].try_into().unwrap()), 0.625);
        assert_eq!(&bytes[772..779], [1, 1, 0, 0, 1, 1, GraspQuality::ANATOMICAL_PLAUSIBLE]);
        assert_eq!(f64_at(&bytes, 784 + 136), 0.05);
        assert_eq!(back::<HandGrasp>(&bytes), sample_grasp());
    }

    #[test]
    fn hand_grasp_array_round_trips_with_a_counted_sequence() {
        let msg = HandGraspArray {
            header: Header { stamp: Time::new(12, 34), frame_id: "camera".into() },
            detection_id: "d7".into(),
            object_name: "003_cracker_box".into(),
            model_id: "m1".into(),
            grasps: vec![sample_grasp(), HandGrasp { sample_index: 8, ..sample_grasp() }],
            requested: 16,
            message: "two".into(),
        };
        let bytes = payload(&msg);
        assert_eq!(back::<HandGraspArray>(&bytes), msg);
        // stamp (8) | frame_id len 4 + "camera\0" 7 = 19 -> pad to 20 | detection_id 4 + 3 = 27 ->
        // 28 | object_name 4 + 16 = 48 | model_id 4 + 3 = 55 -> 56 | count 4 = 60 -> pad to 64
        // (Point is 8-aligned) | 930 -> 994 -> 1000 | 930 -> 1930 | requested 1932 | message
        assert_eq!(string_at(&bytes, 20), "d7");
        assert_eq!(u32_at(&bytes, 56), 2);
        assert_eq!(u32_at(&bytes, 1932), 16);
        assert_eq!(string_at(&bytes, 1936), "two");
        assert_eq!(bytes.len(), 1944);
    }

    #[test]
    fn object_box_corners_are_a_fixed_array() {
        let b = ObjectBox {
            header: Header { stamp: Time::new(1, 2), frame_id: String::new() },
            object_name: String::new(),
            corners: std::array::from_fn(|k| Point { x: k as f64, y: 0.0, z: 0.0 }),
        };
        let bytes = payload(&b);
        // stamp 8 | frame_id 4 + 1 = 13 -> 16 | object_name 4 + 1 = 21 -> 24 | 8 x 24
        assert_eq!(bytes.len(), 24 + 8 * 24);
        assert_eq!(back::<ObjectBox>(&bytes), b);
    }

    #[test]
    fn truncated_bytes_are_an_error_not_a_panic() {
        let bytes = payload(&sample_grasp());
        let r = deserialize_from_cdr_with_rep_id::<HandGrasp>(
            &bytes[..100],
            RepresentationIdentifier::CDR_LE,
        );
        assert!(r.is_err());
    }

    #[test]
    fn grasp_quality_packs_its_booleans_as_bytes() {
        let q = GraspQuality {
            penetration_depth: 0.004,
            fingertip_contact: [true, false, true, false, false],
            thumb_opposed: true,
            anatomical: GraspQuality::ANATOMICAL_IMPLAUSIBLE,
        };
        let bytes = payload(&q);
        // float32 4 | bool[5] 5 | bool | uint8: 11 bytes, no padding
        assert_eq!(bytes, [&0.004f32.to_le_bytes()[..], &[1, 0, 1, 0, 0, 1, 2]].concat());
        assert_eq!(back::<GraspQuality>(&bytes), q);
    }

    fn gripper(width: f64) -> GripperGrasp {
        let pose = Pose {
            position: Point { x: 0.1, y: 0.0, z: 0.4 },
            orientation: Quaternion { x: 0.0, y: 0.0, z: 0.6, w: 0.8 },
        };
        GripperGrasp {
            pose,
            pregrasp_pose: Pose { position: Point { z: 0.3, ..pose.position }, ..pose },
            approach: Vector3 { x: 0.0, y: 0.0, z: 1.0 },
            width,
            mode: GripperGrasp::POWER,
            feasible: width < 0.08,
        }
    }

    #[test]
    fn gripper_grasp_ends_with_two_bytes_after_its_doubles() {
        let bytes = payload(&gripper(0.05));
        // Pose 56 | Pose 56 | Vector3 24 | float64 8 = 144 | uint8 mode | bool feasible
        assert_eq!(bytes.len(), 146);
        assert_eq!(f64_at(&bytes, 56 + 16), 0.3); // pregrasp z
        assert_eq!(f64_at(&bytes, 136), 0.05);
        assert_eq!(&bytes[144..], [GripperGrasp::POWER, 1]);
        assert_eq!(back::<GripperGrasp>(&bytes), gripper(0.05));
        let many = vec![gripper(0.05), gripper(0.09)];
        // in a sequence the second element realigns to 8: 4 (count) -> 8, + 146 = 154 -> 160
        let seq = payload(&many);
        assert_eq!(seq.len(), 160 + 146);
        assert_eq!(f64_at(&seq, 160 + 136), 0.09);
        assert_eq!(back::<Vec<GripperGrasp>>(&seq), many);
    }

    fn request() -> GenerateGraspsRequest {
        let detection = Detection3D {
            header: Header { stamp: Time::new(3, 0), frame_id: "cam".into() },
            bbox: BoundingBox3D {
                center: Pose::default(),
                size: Vector3 { x: 0.1, y: 0.06, z: 0.04 },
            },
            id: "d0".into(),
            ..Default::default()
        };
        GenerateGraspsRequest {
            detections: Detection3DArray {
                header: Header { stamp: Time::new(3, 0), frame_id: "cam".into() },
                detections: vec![detection],
            },
            num_samples: 4,
            use_seed: true,
            seed: 1 << 40,
            target_frame: "base_link".into(),
            approach_direction: Vector3 { x: 0.0, y: 0.0, z: -1.0 },
            approach_max_angle: 45.0,
        }
    }

    #[test]
    fn generate_grasps_request_fields_follow_the_detections() {
        let r = request();
        let bytes = payload(&r);
        // detections: stamp 8 | "cam" 4 + 4 = 16 | count 4 = 20 | Detection3D: stamp 8 = 28 |
        // "cam" 8 = 36 | results count 4 = 40 | bbox 80 = 120 | "d0" 4 + 3 = 127
        // then num_samples -> 128 + 4 = 132 | use_seed 133 | seed (8-aligned) 136 + 8 = 144 |
        // target_frame 4 + 10 = 158 -> approach_direction at 160 + 24 = 184 | max angle 192
        assert_eq!(string_at(&bytes, 120), "d0");
        assert_eq!(u32_at(&bytes, 128), 4);
        assert_eq!(bytes[132], 1);
        assert_eq!(u64::from_le_bytes(bytes[136..144].try_into().unwrap()), 1 << 40);
        assert_eq!(string_at(&bytes, 144), "base_link");
        assert_eq!(f64_at(&bytes, 160 + 16), -1.0);
        assert_eq!(f64_at(&bytes, 184), 45.0);
        assert_eq!(bytes.len(), 192);
        assert_eq!(back::<GenerateGraspsRequest>(&bytes), r);
    }

    #[test]
    fn generate_grasps_response_carries_success_message_and_answer() {
        let resp = GenerateGraspsResponse {
            success: false,
            message: "no detections".into(),
            grasps: DetectionGrasps {
                header: Header { stamp: Time::new(3, 0), frame_id: "cam".into() },
                model_id: "m".into(),
                objects: vec![HandGraspArray {
                    object_name: "mug".into(),
                    grasps: vec![sample_grasp()],
                    ..Default::default()
                }],
                skipped: 2,
            },
        };
        let bytes = payload(&resp);
        // success 1 -> 4 | "no detections" 4 + 14 = 22 -> 24 | stamp 8 = 32 | "cam" 8 = 40 |
        // "m" 4 + 2 = 46 -> 48 | objects count 52 | HandGraspArray: stamp 60 | "" 4 + 1 = 65 -> 68 |
        // detection_id "" 73 -> 76 | "mug" 84 | model_id "" 89 -> 92 | grasps count 96 |
        // HandGrasp (8-aligned) 96 + 930 = 1026 | requested 1028 | message "" 1037 -> skipped 1040
        assert_eq!(bytes[0], 0);
        assert_eq!(string_at(&bytes, 4), "no detections");
        assert_eq!(string_at(&bytes, 76), "mug");
        assert_eq!(u32_at(&bytes, 92), 1);
        assert_eq!(u32_at(&bytes, 1040), 2);
        assert_eq!(bytes.len(), 1044);
        assert_eq!(back::<GenerateGraspsResponse>(&bytes), resp);
    }
}
