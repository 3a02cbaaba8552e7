//! vision_msgs (4.1.1, Jazzy; definitions in `../shared/ros_interfaces/vision_msgs`): 3D detections.

use serde::{Deserialize, Serialize};

use super::{Header, Pose, PoseWithCovariance, Vector3};

/// vision_msgs/ObjectHypothesis.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ObjectHypothesis {
    pub class_id: String,
    pub score: f64,
}

/// vision_msgs/ObjectHypothesisWithPose.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ObjectHypothesisWithPose {
    pub hypothesis: ObjectHypothesis,
    pub pose: PoseWithCovariance,
}

/// vision_msgs/BoundingBox3D: `center` is the box's pose, `size` its extents along the pose's x, y, z.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct BoundingBox3D {
    pub center: Pose,
    pub size: Vector3,
}

/// vision_msgs/Detection3D.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Detection3D {
    pub header: Header,
    pub results: Vec<ObjectHypothesisWithPose>,
    pub bbox: BoundingBox3D,
    pub id: String,
}

/// vision_msgs/Detection3DArray (input, `object/detections`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Detection3DArray {
    pub header: Header,
    pub detections: Vec<Detection3D>,
}

#[cfg(test)]
mod tests {
    use super::super::cdr_test::{back, f64_at, payload, string_at, u32_at};
    use super::super::{Point, Quaternion, Time};
    use super::*;

    fn detection(id: &str, score: f64) -> Detection3D {
        let mut pose = PoseWithCovariance::default();
        pose.covariance[35] = 0.01;
        Detection3D {
            header: Header { stamp: Time::new(4, 5), frame_id: "cam".into() },
            results: vec![ObjectHypothesisWithPose {
                hypothesis: ObjectHypothesis { class_id: "mug".into(), score },
                pose,
            }],
            bbox: BoundingBox3D {
                center: Pose {
                    position: Point { x: 0.1, y: 0.2, z: 0.7 },
                    orientation: Quaternion { x: 0.0, y: 0.6, z: 0.0, w: 0.8 },
                },
                size: Vector3 { x: 0.08, y: 0.12, z: 0.09 },
            },
            id: id.into(),
        }
    }

    #[test]
    fn detection_3d_lays_out_results_box_and_id_in_order() {
        let d = detection("d0", 0.9);
        let bytes = payload(&d);
        // stamp 8 | "cam" 4 + 4 = 16 | results count 4 = 20 | class_id "mug" 4 + 4 = 28 |
        // score (8-aligned) 32 + 8 = 40 | PoseWithCovariance 56 + 288 = 384 | bbox center 56 = 440 |
        // size 24 = 464 | id "d0" 4 + 3 = 471
        assert_eq!(u32_at(&bytes, 16), 1);
        assert_eq!(string_at(&bytes, 20), "mug");
        assert_eq!(f64_at(&bytes, 32), 0.9);
        assert_eq!(f64_at(&bytes, 96 + 8 * 35), 0.01);
        assert_eq!(f64_at(&bytes, 384 + 16), 0.7);
        assert_eq!(f64_at(&bytes, 384 + 48), 0.8);
        assert_eq!(f64_at(&bytes, 440), 0.08);
        assert_eq!(string_at(&bytes, 464), "d0");
        assert_eq!(bytes.len(), 471);
        assert_eq!(back::<Detection3D>(&bytes), d);
    }

    #[test]
    fn detection_3d_array_realigns_each_detection() {
        let a = Detection3DArray {
            header: Header { stamp: Time::new(4, 5), frame_id: "camera_optical".into() },
            detections: vec![detection("d0", 0.9), detection("d1", 0.4)],
        };
        let bytes = payload(&a);
        // stamp 8 | "camera_optical" 4 + 15 = 27 -> 28 | count 32 | detection 0 from 32: its
        // fields sit as alone but 32 on (32 is 8-aligned), ending at 32 + 471 = 503 -> 504 |
        // detection 1 from 504, also 8-aligned, ending at 504 + 471 = 975
        assert_eq!(u32_at(&bytes, 28), 2);
        assert_eq!(string_at(&bytes, 32 + 464), "d0");
        assert_eq!(f64_at(&bytes, 504 + 32), 0.4);
        assert_eq!(string_at(&bytes, 504 + 464), "d1");
        assert_eq!(bytes.len(), 975);
        assert_eq!(back::<Detection3DArray>(&bytes), a);
    }
}
