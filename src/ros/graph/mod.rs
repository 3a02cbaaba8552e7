//! The node in the ROS graph: its command line, its resolved names, the DDS context it joins, the
//! QoS of its entities, and what discovery says of its readers.

pub mod args;
pub mod context;
pub mod qos;
pub mod reader_mix;

use crate::ros::params::NodeParams;
use args::{ArgsError, RosArgs};
use context::localhost_only_from_env;

/// The topics, relative to the node's namespace before remapping.
pub const POSE_TOPIC: &str = "object/pose";
pub const BOX_TOPIC: &str = "object/box";
pub const HANDS_TOPIC: &str = "grasp/hands";
pub const MARKERS_TOPIC: &str = "grasp/markers";
pub const DETECTIONS_TOPIC: &str = "object/detections";
pub const DETECTION_GRASPS_TOPIC: &str = "grasp/detection_grasps";
pub const GRIPPER_POSES_TOPIC: &str = "grasp/gripper_poses";
pub const SERVICE_NAME: &str = "~/generate_grasps";
/// tf2_ros's topics; absolute, so a namespace does not move them (a remap does).
pub const TF_TOPIC: &str = "/tf";
pub const TF_STATIC_TOPIC: &str = "/tf_static";
/// diagnostic_updater's topic; absolute, as `/tf` is.
pub const DIAGNOSTICS_TOPIC: &str = "/diagnostics";

/// The node's resolved names and parameters.
#[derive(Debug, Clone)]
pub struct NodeSetup {
    pub namespace: String,
    pub node_name: String,
    pub params: NodeParams,
    pub pose_topic: String,
    pub box_topic: String,
    pub hands_topic: String,
    pub markers_topic: String,
    pub detections_topic: String,
    pub detection_grasps_topic: String,
    pub gripper_poses_topic: String,
    pub service_name: String,
    /// tf2_ros's `/tf` and `/tf_static`, after remapping.
    pub tf_topic: String,
    pub tf_static_topic: String,
    pub diagnostics_topic: String,
    pub rosout: bool,
    pub domain_id: u16,
    /// DDS discovery and multicast on the loopback interface only (ROS_AUTOMATIC_DISCOVERY_RANGE).
    pub localhost_only: bool,
}

impl NodeSetup {
    /// Resolves the command line; `domain_id` as ROS_DOMAIN_ID gives it.
    pub fn from_args(args: &RosArgs, domain_id: u16) -> Result<NodeSetup, ArgsError> {
        Ok(NodeSetup {
            namespace: args.namespace()?,
            node_name: args.node_name().to_string(),
            params: args.node_params()?,
            pose_topic: args.resolve_topic(POSE_TOPIC)?,
            box_topic: args.resolve_topic(BOX_TOPIC)?,
            hands_topic: args.resolve_topic(HANDS_TOPIC)?,
            markers_topic: args.resolve_topic(MARKERS_TOPIC)?,
            detections_topic: args.resolve_topic(DETECTIONS_TOPIC)?,
            detection_grasps_topic: args.resolve_topic(DETECTION_GRASPS_TOPIC)?,
            gripper_poses_topic: args.resolve_topic(GRIPPER_POSES_TOPIC)?,
            service_name: args.resolve_topic(SERVICE_NAME)?,
            tf_topic: args.resolve_topic(TF_TOPIC)?,
            tf_static_topic: args.resolve_topic(TF_STATIC_TOPIC)?,
            diagnostics_topic: args.resolve_topic(DIAGNOSTICS_TOPIC)?,
            rosout: !args.disable_rosout,
            domain_id,
            localhost_only: localhost_only_from_env(),
        })
    }

    pub fn node_fqn(&self) -> String {
        if self.namespace == "/" {
            format!("/{}", self.node_name)
        } else {
            format!("{}/{}", self.namespace, self.node_name)
        }
    }
}
