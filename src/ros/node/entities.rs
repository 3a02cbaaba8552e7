//! The node's DDS entities, made from its resolved names and the QoS of [`crate::ros::graph::qos`]:
//! the subscriptions and the server it answers, and the publishers its answers go out on.

use anyhow::{anyhow, Result};
use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, Publisher, QosProfile, Server, ServiceMapping,
    Subscription,
};

use super::worker::Outputs;
use crate::ros::graph::qos::{output_policies, service_qos, tf_qos, topic_qos};
use crate::ros::graph::reader_mix::TopicReaders;
use crate::ros::graph::NodeSetup;
use crate::ros::msgs::{
    type_names, Detection3DArray, DetectionGrasps, DiagnosticArray, GenerateGraspsRequest,
    GenerateGraspsResponse, HandGraspArray, MarkerArray, ObjectBox, PoseArray, PoseStamped,
    TFMessage,
};
use crate::ros::params::QosReliability;

/// What the node reads: its three input topics, tf2_ros's two, and the generate_grasps server.
pub(super) struct Inputs {
    pub pose: Subscription<PoseStamped>,
    pub object_box: Subscription<ObjectBox>,
    pub detections: Subscription<Detection3DArray>,
    pub tf: Subscription<TFMessage>,
    pub tf_static: Subscription<TFMessage>,
    pub server: Server<GenerateGraspsRequest, GenerateGraspsResponse>,
}

fn dds(e: impl std::fmt::Debug) -> anyhow::Error {
    anyhow!("DDS: {e:?}")
}

impl Inputs {
    pub fn create(node: &mut Node, setup: &NodeSetup) -> Result<Inputs> {
        let p = &setup.params;
        let qos = topic_qos(p.qos_reliability, p.qos_depth);
        let (tf_qos, tf_static_qos) = tf_qos();
        let pose = node_topic(node, &setup.pose_topic, type_names::pose_stamped(), &qos)?;
        let object_box = node_topic(node, &setup.box_topic, type_names::object_box(), &qos)?;
        let detections =
            node_topic(node, &setup.detections_topic, type_names::detection_3d_array(), &qos)?;
        let tf = node_topic(node, &setup.tf_topic, type_names::tf_message(), &tf_qos)?;
        let tf_static =
            node_topic(node, &setup.tf_static_topic, type_names::tf_message(), &tf_static_qos)?;
        let service = Name::parse(&setup.service_name)
            .map_err(|e| anyhow!("service {}: {e}", setup.service_name))?;
        Ok(Inputs {
            pose: node.create_subscription(&pose, Some(qos.clone())).map_err(dds)?,
            object_box: node.create_subscription(&object_box, Some(qos.clone())).map_err(dds)?,
            detections: node.create_subscription(&detections, Some(qos)).map_err(dds)?,
            tf: node.create_subscription(&tf, Some(tf_qos)).map_err(dds)?,
            tf_static: node.create_subscription(&tf_static, Some(tf_static_qos)).map_err(dds)?,
            server: node
                .create_server(
                    ServiceMapping::Enhanced,
                    &service,
                    &type_names::generate_grasps(),
                    service_qos(),
                    service_qos(),
                )
                .map_err(|e| anyhow!("service {}: {e:?}", setup.service_name))?,
        })
    }
}

/// The node's four publishers, on topics whose writers keep at most `output_max_samples`.
pub(super) fn create_outputs(
    context: &Context,
    node: &mut Node,
    node_name: &NodeName,
    setup: &NodeSetup,
) -> Result<Outputs> {
    let p = &setup.params;
    let qos = topic_qos(p.qos_reliability, p.qos_depth);
    let output = |fqn: &str, type_name| {
        output_topic(context, node_name, fqn, type_name, &qos, p.output_max_samples)
    };
    let hands = output(&setup.hands_topic, type_names::hand_grasp_array())?;
    let detection_grasps = output(&setup.detection_grasps_topic, type_names::detection_grasps())?;
    let gripper_poses = output(&setup.gripper_poses_topic, type_names::pose_array())?;
    let markers = output(&setup.markers_topic, type_names::marker_array())?;
    Ok(Outputs {
        hands: node.create_publisher::<HandGraspArray>(&hands, Some(qos.clone())).map_err(dds)?,
        detection_grasps: node
            .create_publisher::<DetectionGrasps>(&detection_grasps, Some(qos.clone()))
            .map_err(dds)?,
        gripper_poses: node
            .create_publisher::<PoseArray>(&gripper_poses, Some(qos.clone()))
            .map_err(dds)?,
        markers: node.create_publisher::<MarkerArray>(&markers, Some(qos)).map_err(dds)?,
        markers_readers: TopicReaders::new(&setup.markers_topic),
        context: context.clone(),
        hands_topic: setup.hands_topic.clone(),
    })
}

fn node_topic(
    node: &Node,
    fqn: &str,
    type_name: MessageTypeName,
    qos: &QosProfile,
) -> Result<rustdds::Topic> {
    let name = Name::parse(fqn).map_err(|e| anyhow!("topic {fqn}: {e}"))?;
    node.create_topic(&name, type_name, qos).map_err(|e| anyhow!("topic {fqn}: {e:?}"))
}

/// The /diagnostics publisher: reliable, volatile, keep last 1, as diagnostic_updater's.
pub(super) fn create_diagnostics(
    node: &mut Node,
    setup: &NodeSetup,
) -> Result<Publisher<DiagnosticArray>> {
    let qos = topic_qos(QosReliability::Reliable, 1);
    let topic = node_topic(node, &setup.diagnostics_topic, type_names::diagnostic_array(), &qos)?;
    node.create_publisher::<DiagnosticArray>(&topic, Some(qos)).map_err(dds)
}

/// An output topic with [`output_policies`]. The writer the node creates on it inherits the
/// limits (writer QoS = publisher's, modified by the topic's, modified by the profile, which sets
/// no resource limits), and it stays one of the node's publishers in the ROS graph.
fn output_topic(
    context: &Context,
    node_name: &NodeName,
    fqn: &str,
    type_name: MessageTypeName,
    qos: &QosProfile,
    max_samples: usize,
) -> Result<rustdds::Topic> {
    let name = Name::parse(fqn).map_err(|e| anyhow!("topic {fqn}: {e}"))?;
    let dds_name = name.to_dds_name("rt", node_name, "");
    context
        .domain_participant()
        .create_topic(
            dds_name,
            type_name.dds_msg_type(),
            &output_policies(qos, max_samples),
            rustdds::TopicKind::NoKey,
        )
        .map_err(|e| anyhow!("topic {fqn}: {e:?}"))
}
