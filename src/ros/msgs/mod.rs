//! The ROS 2 messages the node speaks, as serde types whose CDR encoding is the one rmw_fastrtps and
//! rmw_cyclonedds use (field order is wire order), one file per ROS package.
//!
//! CDR writes a fixed-size array `T[N]` as N elements with no length and a sequence `T[]` as a `u32`
//! count then the elements; every primitive is aligned to its own size (8 at most) from the start of
//! the payload. serde derives arrays only up to 32 elements, so longer fixed arrays (`float32[48]`,
//! `float64[36]`) go through [`fixed_array`], which writes them as a tuple (no length), exactly as
//! serde does for the short ones.
//!
//! Every type is re-exported here, so `crate::ros::msgs::Pose` and
//! `crate::ros::msgs::geometry_msgs::Pose` name the same type.

use ros2_client::{MessageTypeName, ServiceTypeName};

pub mod builtin_interfaces;
pub mod diagnostic_msgs;
pub mod geometry_msgs;
pub mod grasp_pose_msgs;
pub mod std_msgs;
pub mod tf2_msgs;
pub mod vision_msgs;
pub mod visualization_msgs;

pub use builtin_interfaces::{Duration, Time};
pub use diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
pub use geometry_msgs::{
    Point, Pose, PoseArray, PoseStamped, PoseWithCovariance, Quaternion, Transform,
    TransformStamped, Vector3,
};
pub use grasp_pose_msgs::{
    DetectionGrasps, GenerateGraspsRequest, GenerateGraspsResponse, GraspQuality, GripperGrasp,
    HandGrasp, HandGraspArray, ObjectBox,
};
pub use std_msgs::{ColorRGBA, Header};
pub use tf2_msgs::TFMessage;
pub use vision_msgs::{
    BoundingBox3D, Detection3D, Detection3DArray, ObjectHypothesis, ObjectHypothesisWithPose,
};
pub use visualization_msgs::{CompressedImage, Marker, MarkerArray, MeshFile, UVCoordinate};

/// The ROS type names of the messages and services, for topic and service creation.
pub mod type_names {
    use super::{MessageTypeName, ServiceTypeName};

    pub fn pose_stamped() -> MessageTypeName {
        MessageTypeName::new("geometry_msgs", "PoseStamped")
    }
    pub fn pose_array() -> MessageTypeName {
        MessageTypeName::new("geometry_msgs", "PoseArray")
    }
    pub fn object_box() -> MessageTypeName {
        MessageTypeName::new("grasp_pose_msgs", "ObjectBox")
    }
    pub fn hand_grasp_array() -> MessageTypeName {
        MessageTypeName::new("grasp_pose_msgs", "HandGraspArray")
    }
    pub fn detection_grasps() -> MessageTypeName {
        MessageTypeName::new("grasp_pose_msgs", "DetectionGrasps")
    }
    pub fn diagnostic_array() -> MessageTypeName {
        MessageTypeName::new("diagnostic_msgs", "DiagnosticArray")
    }
    pub fn marker_array() -> MessageTypeName {
        MessageTypeName::new("visualization_msgs", "MarkerArray")
    }
    pub fn detection_3d_array() -> MessageTypeName {
        MessageTypeName::new("vision_msgs", "Detection3DArray")
    }
    pub fn tf_message() -> MessageTypeName {
        MessageTypeName::new("tf2_msgs", "TFMessage")
    }
    /// grasp_pose_msgs/srv/GenerateGrasps: on DDS its request and response topics carry
    /// `grasp_pose_msgs::srv::dds_::GenerateGrasps_Request_` and `..._Response_`.
    pub fn generate_grasps() -> ServiceTypeName {
        ServiceTypeName::new("grasp_pose_msgs", "GenerateGrasps")
    }
}

/// serde for `[T; N]` of any N, encoded as a tuple: in CDR, N elements with no length prefix.
pub mod fixed_array {
    use std::marker::PhantomData;

    use serde::de::{Deserialize, Deserializer, Error, SeqAccess, Visitor};
    use serde::ser::{Serialize, SerializeTuple, Serializer};

    pub fn serialize<S: Serializer, T: Serialize, const N: usize>(
        a: &[T; N],
        s: S,
    ) -> Result<S::Ok, S::Error> {
        let mut t = s.serialize_tuple(N)?;
        for v in a {
            t.serialize_element(v)?;
        }
        t.end()
    }

    pub fn deserialize<'de, D, T, const N: usize>(d: D) -> Result<[T; N], D::Error>
    where
        D: Deserializer<'de>,
        T: Deserialize<'de> + Copy + Default,
    {
        struct ArrayVisitor<T, const N: usize>(PhantomData<T>);

        impl<'de, T: Deserialize<'de> + Copy + Default, const N: usize> Visitor<'de>
            for ArrayVisitor<T, N>
        {
            type Value = [T; N];

            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                write!(f, "an array of {N} elements")
            }

            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<[T; N], A::Error> {
                let mut out = [T::default(); N];
                for (i, slot) in out.iter_mut().enumerate() {
                    *slot =
                        seq.next_element()?.ok_or_else(|| A::Error::invalid_length(i, &self))?;
                }
                Ok(out)
            }
        }

        d.deserialize_tuple(N, ArrayVisitor::<T, N>(PhantomData))
    }
}

/// CDR helpers for the tests of every message file.
#[cfg(test)]
pub(crate) mod cdr_test {
    use rustdds::serialization::{deserialize_from_cdr_with_rep_id, to_writer_with_rep_id};
    use rustdds::RepresentationIdentifier;
    use serde::{Deserialize, Serialize};

    /// The CDR bytes (little endian) without the encapsulation header, so that offsets are the ones
    /// alignment is counted from.
    pub(crate) fn payload<T: Serialize>(v: &T) -> Vec<u8> {
        let mut out = Vec::new();
        to_writer_with_rep_id(&mut out, v, RepresentationIdentifier::CDR_LE).unwrap();
        out
    }

    pub(crate) fn back<T: for<'de> Deserialize<'de>>(bytes: &[u8]) -> T {
        deserialize_from_cdr_with_rep_id::<T>(bytes, RepresentationIdentifier::CDR_LE).unwrap().0
    }

    pub(crate) fn u32_at(bytes: &[u8], at: usize) -> u32 {
        u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap())
    }

    pub(crate) fn f64_at(bytes: &[u8], at: usize) -> f64 {
        f64::from_le_bytes(bytes[at..at + 8].try_into().unwrap())
    }

    /// The CDR string at `at`: its u32 length (terminating NUL included), then the text.
    pub(crate) fn string_at(bytes: &[u8], at: usize) -> &str {
        let n = u32_at(bytes, at) as usize;
        std::str::from_utf8(&bytes[at + 4..at + 4 + n - 1]).unwrap()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn service_type_names_are_those_rmw_fastrtps_uses_on_dds() {
        let t = type_names::generate_grasps();
        assert_eq!((t.package_name(), t.type_name()), ("grasp_pose_msgs", "GenerateGrasps"));
        assert_eq!(
            type_names::detection_3d_array().dds_msg_type(),
            "vision_msgs::msg::dds_::Detection3DArray_"
        );
        assert_eq!(type_names::tf_message().dds_msg_type(), "tf2_msgs::msg::dds_::TFMessage_");
        assert_eq!(type_names::pose_array().dds_msg_type(), "geometry_msgs::msg::dds_::PoseArray_");
    }
}
