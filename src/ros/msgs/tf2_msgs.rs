//! tf2_msgs (Jazzy; definition in `../shared/ros_interfaces/tf2_msgs`): what `/tf` and `/tf_static` carry.

use serde::{Deserialize, Serialize};

use super::TransformStamped;

/// tf2_msgs/TFMessage.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TFMessage {
    pub transforms: Vec<TransformStamped>,
}

#[cfg(test)]
mod tests {
    use super::super::cdr_test::{back, f64_at, payload, string_at, u32_at};
    use super::super::{Header, Quaternion, Time, Transform, Vector3};
    use super::*;

    fn edge(parent: &str, child: &str, x: f64) -> TransformStamped {
        TransformStamped {
            header: Header { stamp: Time::new(10, 500), frame_id: parent.into() },
            child_frame_id: child.into(),
            transform: Transform {
                translation: Vector3 { x, y: 0.0, z: 0.0 },
                rotation: Quaternion::IDENTITY,
            },
        }
    }

    #[test]
    fn tf_message_aligns_each_transform_from_the_start_of_the_payload() {
        let m = TFMessage {
            transforms: vec![edge("base_link", "camera", 0.25), edge("world", "base_link", -1.5)],
        };
        let bytes = payload(&m);
        // count 4 | stamp 12 | "base_link" 4 + 10 = 26 -> 28 | "camera" 4 + 7 = 39 -> 40 | 56 = 96 |
        // stamp 104 | "world" 4 + 6 = 114 -> 116 | "base_link" 130 -> 136 | 56 = 192
        assert_eq!(u32_at(&bytes, 0), 2);
        assert_eq!(string_at(&bytes, 12), "base_link");
        assert_eq!(string_at(&bytes, 28), "camera");
        assert_eq!(f64_at(&bytes, 40), 0.25);
        assert_eq!(string_at(&bytes, 104), "world");
        assert_eq!(string_at(&bytes, 116), "base_link");
        assert_eq!(f64_at(&bytes, 136), -1.5);
        assert_eq!(bytes.len(), 192);
        assert_eq!(back::<TFMessage>(&bytes), m);
    }
}
