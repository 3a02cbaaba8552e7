//! The node's robot-facing side over DDS on loopback: vision_msgs detection arrays in,
//! grasp/detection_grasps and grasp/gripper_poses out, answers placed in target_frame through
//! /tf and /tf_static, and the generate_grasps service. Every test has its own ROS domain.

mod node_support;

use std::time::Duration;

use grasp_pose_gen::geometry::RigidTransform;
use grasp_pose_gen::model::kernels::Scratch;
use grasp_pose_gen::ros::answer::{answer_objects, Placement};
use grasp_pose_gen::ros::client::take_answer;
use grasp_pose_gen::ros::diagnostics::reasons::Reason;
use grasp_pose_gen::ros::graph::context::dds_context;
use grasp_pose_gen::ros::graph::qos::service_qos;
use grasp_pose_gen::ros::input::detections::detection_requests;
use grasp_pose_gen::ros::msgs::*;
use grasp_pose_gen::ros::node::{answer_settings, load_model};
use grasp_pose_gen::ros::params::{InputConvention, NodeParams};
use nalgebra::{UnitQuaternion, Vector3 as V3};
use node_support::*;
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{
    Client, Context, Name, Node, NodeName, NodeOptions, Publisher, QosProfile, ServiceMapping,
    Subscription,
};

const ANSWER_TIMEOUT: Duration = Duration::from_secs(5);

fn qos(durability: Durability) -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::DEFAULT)
        .durability(durability)
        .history(History::KeepLast { depth: 100 })
}

/// A perception stack, a TF broadcaster and a planner in one node.
struct Peer {
    detections: Publisher<Detection3DArray>,
    tf: Publisher<TFMessage>,
    tf_static: Publisher<TFMessage>,
    answers: Subscription<DetectionGrasps>,
    poses: Subscription<PoseArray>,
    client: Client<GenerateGraspsRequest, GenerateGraspsResponse>,
    node: Node,
    _spinner: std::thread::JoinHandle<()>,
    _context: Context,
}

impl Peer {
    fn new(domain: u16) -> Peer {
        let context = dds_context(domain, true).unwrap();
        let options = NodeOptions::new().enable_rosout(false).start_parameter_services(false);
        let mut node = context.new_node(NodeName::new("/", "peer").unwrap(), options).unwrap();
        let topic = |node: &Node, name: &str, t, q: &QosProfile| {
            node.create_topic(&Name::parse(name).unwrap(), t, q).unwrap()
        };
        let (volatile, latched) = (qos(Durability::Volatile), qos(Durability::TransientLocal));
        let det_t = topic(&node, "/object/detections", type_names::detection_3d_array(), &volatile);
        let tf_t = topic(&node, "/tf", type_names::tf_message(), &volatile);
        let tf_static_t = topic(&node, "/tf_static", type_names::tf_message(), &latched);
        let answers_t =
            topic(&node, "/grasp/detection_grasps", type_names::detection_grasps(), &volatile);
        let poses_t = topic(&node, "/grasp/gripper_poses", type_names::pose_array(), &volatile);
        let client = node
            .create_client(
                ServiceMapping::Enhanced,
                &Name::parse("/grasp_pose_gen/generate_grasps").unwrap(),
                &type_names::generate_grasps(),
                service_qos(),
                service_qos(),
            )
            .unwrap();
        let peer_parts = (
            node.create_publisher(&det_t, Some(volatile.clone())).unwrap(),
            node.create_publisher(&tf_t, Some(volatile.clone())).unwrap(),
            node.create_publisher(&tf_static_t, Some(latched)).unwrap(),
            node.create_subscription(&answers_t, Some(volatile.clone())).unwrap(),
            node.create_subscription(&poses_t, Some(volatile)).unwrap(),
        );
        let spinner = node.spinner().unwrap();
        let spinner = std::thread::spawn(move || {
            let _ = futures::executor::block_on(spinner.spin());
        });
        let (detections, tf, tf_static, answers, poses) = peer_parts;
        Peer {
            detections,
            tf,
            tf_static,
            answers,
            poses,
            client,
            node,
            _spinner: spinner,
            _context: context,
        }
    }

    fn wait_for(&self, stamp: Time, timeout: Duration) -> Option<DetectionGrasps> {
        take_answer(&self.answers, timeout, |m| m.header.stamp == stamp)
    }

    fn poses_for(&self, stamp: Time, timeout: Duration) -> Option<PoseArray> {
        take_answer(&self.poses, timeout, |m| m.header.stamp == stamp)
    }

    /// Probes with one detection in `frame` until the node answers (discovery done both ways).
    fn warm_up(&self, frame: &str) {
        for k in 1..=60 {
            let t = Time::new(k, 0);
            self.detections
                .publish(array(
                    t,
                    frame,
                    vec![detection("probe", [0.0, 0.0, -0.5], [0.06, 0.2, 0.06])],
                ))
                .unwrap();
            if self.wait_for(t, Duration::from_millis(250)).is_some() {
                std::thread::sleep(Duration::from_millis(100));
                while let Ok(Some(_)) = self.answers.take() {}
                while let Ok(Some(_)) = self.poses.take() {}
                return;
            }
        }
        panic!("the node answered no probe");
    }

    fn call(&self, req: GenerateGraspsRequest) -> GenerateGraspsResponse {
        let rt = tokio::runtime::Builder::new_current_thread().enable_time().build().unwrap();
        rt.block_on(async {
            let call = async {
                self.client.wait_for_service(&self.node).await;
                self.client.async_call_service(req).await
            };
            tokio::time::timeout(Duration::from_secs(10), call)
                .await
                .expect("an answer in time")
                .expect("a response")
        })
    }
}

fn detection(id: &str, centre: [f64; 3], size: [f64; 3]) -> Detection3D {
    Detection3D {
        results: vec![ObjectHypothesisWithPose {
            hypothesis: ObjectHypothesis { class_id: format!("{id}_class"), score: 0.9 },
            ..Default::default()
        }],
        bbox: BoundingBox3D {
            center: Pose {
                position: Point { x: centre[0], y: centre[1], z: centre[2] },
                orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 },
            },
            size: Vector3 { x: size[0], y: size[1], z: size[2] },
        },
        id: id.into(),
        ..Default::default()
    }
}

fn array(stamp: Time, frame: &str, detections: Vec<Detection3D>) -> Detection3DArray {
    Detection3DArray { header: Header { stamp, frame_id: frame.into() }, detections }
}

fn three_with_one_bad() -> Vec<Detection3D> {
    vec![
        detection("a", [0.0, 0.05, -0.6], [0.06, 0.2, 0.06]),
        detection("bad", [0.1, 0.0, -0.5], [0.0, 0.1, 0.1]),
        detection("c", [-0.1, 0.0, -0.7], [0.1, 0.08, 0.08]),
    ]
}

/// What the node answers for `msg`, computed here without DDS, in the input's frame or placed.
fn expected(
    params: &NodeParams,
    msg: &Detection3DArray,
    placement: Option<Placement>,
) -> Vec<HandGraspArray> {
    let params = NodeParams { model_path: model_dir(), ..params.clone() };
    let model = load_model(&params).unwrap();
    let settings = answer_settings(&params, &model).unwrap();
    let batch = detection_requests(msg, InputConvention::OpenGl, params.max_object_size).unwrap();
    let req = batch.request(msg.header.clone());
    let placement = placement.unwrap_or_else(|| Placement::input_frame(&msg.header));
    answer_objects(&model, &settings, &req, &placement, &mut Scratch::default()).unwrap().objects
}

#[test]
fn a_detection_array_is_answered_object_by_object_and_a_bad_detection_is_skipped() {
    let node = start_node(210, &["-p", "num_samples:=4"]);
    let peer = Peer::new(210);
    peer.warm_up("camera");
    let t = stamp(FIRST_STAMP);
    let msg = array(t, "camera", three_with_one_bad());
    peer.detections.publish(msg.clone()).unwrap();
    let answer = peer.wait_for(t, ANSWER_TIMEOUT).expect("an answer");
    assert_eq!(answer.header, msg.header);
    assert_eq!(answer.skipped, 1);
    let ids: Vec<(&str, &str)> =
        answer.objects.iter().map(|o| (o.detection_id.as_str(), o.object_name.as_str())).collect();
    assert_eq!(ids, [("a", "a_class"), ("c", "c_class")]);
    assert!(answer
        .objects
        .iter()
        .all(|o| o.requested == 4 && o.grasps.len() == 4 && o.header == msg.header));
    assert_eq!(
        answer.objects,
        expected(&NodeParams { num_samples: 4, ..Default::default() }, &msg, None)
    );
    let poses = peer.poses_for(t, ANSWER_TIMEOUT).expect("gripper poses");
    let all: Vec<Pose> =
        answer.objects.iter().flat_map(|o| o.grasps.iter().map(|g| g.gripper.pose)).collect();
    assert_eq!(poses.poses, all);
    // an empty array gets an empty answer
    let t2 = stamp(FIRST_STAMP + 1);
    peer.detections.publish(array(t2, "camera", Vec::new())).unwrap();
    let empty = peer.wait_for(t2, ANSWER_TIMEOUT).expect("an empty answer");
    assert!(empty.objects.is_empty() && empty.skipped == 0);
    let c = node.stop();
    assert_eq!(c.invalid_for(Reason::NonPositiveSize), 1, "{c:?}");
}

fn transform(parent: &str, child: &str, stamp: Time, t: &RigidTransform) -> TransformStamped {
    let q = UnitQuaternion::from_rotation_matrix(&t.rotation);
    TransformStamped {
        header: Header { stamp, frame_id: parent.into() },
        child_frame_id: child.into(),
        transform: Transform {
            translation: Vector3 { x: t.translation.x, y: t.translation.y, z: t.translation.z },
            rotation: Quaternion { x: q.i, y: q.j, z: q.k, w: q.w },
        },
    }
}

fn rigid(axis_angle: [f64; 3], translation: [f64; 3]) -> RigidTransform {
    RigidTransform {
        rotation: nalgebra::Rotation3::new(V3::from(axis_angle)),
        translation: V3::from(translation),
    }
}

#[test]
fn answers_are_placed_in_target_frame_through_a_static_and_a_moving_transform() {
    let node = start_node(
        211,
        &["-p", "num_samples:=3", "-p", "target_frame:=base_link", "-p", "transform_timeout:=1.0"],
    );
    let peer = Peer::new(211);
    peer.warm_up("base_link");
    let t = Time::new(FIRST_STAMP, 500_000_000);
    // base_link -> mount (static); mount -> camera moves between two stamps around t
    let mount = rigid([0.0, 0.0, 0.4], [0.2, 0.0, 1.0]);
    let (before, after) =
        (rigid([0.1, -0.2, 0.0], [0.0, 0.1, 0.3]), rigid([0.3, -0.2, 0.1], [0.1, 0.1, 0.5]));
    let msg = array(t, "camera", three_with_one_bad());
    // the input first: it waits for its transform
    peer.detections.publish(msg.clone()).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    peer.tf_static
        .publish(TFMessage {
            transforms: vec![transform("base_link", "mount", Time::default(), &mount)],
        })
        .unwrap();
    peer.tf
        .publish(TFMessage {
            transforms: vec![transform("mount", "camera", Time::new(FIRST_STAMP, 0), &before)],
        })
        .unwrap();
    peer.tf
        .publish(TFMessage {
            transforms: vec![transform("mount", "camera", Time::new(FIRST_STAMP + 1, 0), &after)],
        })
        .unwrap();
    let answer = peer.wait_for(t, ANSWER_TIMEOUT).expect("an answer once the transforms came");
    assert_eq!(answer.header.frame_id, "base_link");
    // halfway between the two stamps: translation halfway, rotation the slerp's midpoint
    let (qa, qb) = (
        UnitQuaternion::from_rotation_matrix(&before.rotation),
        UnitQuaternion::from_rotation_matrix(&after.rotation),
    );
    let middle = RigidTransform {
        rotation: qa.slerp(&qb, 0.5).to_rotation_matrix(),
        translation: 0.5 * (before.translation + after.translation),
    };
    let base_from_camera = mount.compose(&middle);
    let params = NodeParams { num_samples: 3, ..Default::default() };
    let in_camera = expected(&params, &msg, None);
    for (got, cam) in answer.objects.iter().zip(&in_camera) {
        assert!(got.header.frame_id == "base_link" && got.grasps.len() == cam.grasps.len());
        for (g, c) in got.grasps.iter().zip(&cam.grasps) {
            for (p, q) in g.joints.iter().zip(&c.joints) {
                let moved = base_from_camera.rotation * V3::new(q.x, q.y, q.z)
                    + base_from_camera.translation;
                assert!((moved - V3::new(p.x, p.y, p.z)).norm() < 1e-6, "{p:?} is not {moved:?}");
            }
            let pose = |p: &Pose| V3::new(p.position.x, p.position.y, p.position.z);
            let moved =
                base_from_camera.rotation * pose(&c.gripper.pose) + base_from_camera.translation;
            assert!((moved - pose(&g.gripper.pose)).norm() < 1e-6);
        }
    }
    let poses = peer.poses_for(t, ANSWER_TIMEOUT).expect("gripper poses");
    assert_eq!(poses.header.frame_id, "base_link");
    let c = node.stop();
    assert_eq!(c.invalid_for(Reason::NoTransform), 0, "{c:?}");
}

#[test]
fn an_input_without_a_transform_gets_no_answer_and_is_counted() {
    let node = start_node(
        212,
        &["-p", "target_frame:=base_link", "-p", "transform_timeout:=0.2", "-p", "num_samples:=2"],
    );
    let peer = Peer::new(212);
    peer.warm_up("base_link");
    let t = stamp(FIRST_STAMP);
    peer.detections.publish(array(t, "camera", three_with_one_bad())).unwrap();
    assert!(peer.wait_for(t, Duration::from_millis(800)).is_none(), "answered without a transform");
    let c = node.stop();
    assert_eq!(c.invalid_for(Reason::NoTransform), 1, "{c:?}");
}

fn service_request(detections: Vec<Detection3D>, num_samples: u32) -> GenerateGraspsRequest {
    GenerateGraspsRequest {
        detections: array(stamp(FIRST_STAMP + 3), "camera", detections),
        num_samples,
        use_seed: true,
        seed: 77,
        ..Default::default()
    }
}

#[test]
fn the_service_answers_a_good_request_and_refuses_a_bad_one() {
    let node = start_node(213, &["-p", "num_samples:=2", "-p", "transform_timeout:=0.2"]);
    let peer = Peer::new(213);
    peer.warm_up("camera");
    let good = service_request(three_with_one_bad(), 3);
    let resp = peer.call(good.clone());
    assert!(resp.success, "{}", resp.message);
    assert_eq!(resp.grasps.skipped, 1);
    assert_eq!(
        resp.grasps.objects,
        expected(
            &NodeParams { num_samples: 3, seed: 77, ..Default::default() },
            &good.detections,
            None
        )
    );
    // num_samples 0: the parameter
    let default_count = peer.call(service_request(three_with_one_bad(), 0));
    assert!(default_count.grasps.objects.iter().all(|o| o.grasps.len() == 2));
    let too_many = peer.call(service_request(three_with_one_bad(), 100_000));
    assert!(!too_many.success && too_many.message.contains("num_samples"), "{}", too_many.message);
    let mut zero = three_with_one_bad();
    zero.iter_mut()
        .for_each(|d| d.bbox.center.orientation = Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 0.0 });
    let all_bad = peer.call(service_request(zero, 2));
    assert!(
        all_bad.success && all_bad.grasps.objects.is_empty() && all_bad.grasps.skipped == 3,
        "{all_bad:?}"
    );
    let unknown = peer.call(GenerateGraspsRequest {
        target_frame: "nowhere".into(),
        ..service_request(three_with_one_bad(), 2)
    });
    assert!(!unknown.success && unknown.message.contains("nowhere"), "{}", unknown.message);
    let c = node.stop();
    assert_eq!((c.service_requests, c.service_failures), (5, 2), "{c:?}");
}
