//! grasp_pose_msgs/srv/GenerateGrasps over DDS on loopback: a ros2-client server on
//! `~/generate_grasps` of a node named like ours, and ros2-client clients, with the Enhanced service
//! mapping that rmw_fastrtps_cpp uses (the request id travels as the sample identity, the
//! response names it as its related sample identity). Every test has its own ROS domain.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::Duration;

use grasp_pose_gen::ros::graph::args::parse_ros_args;
use grasp_pose_gen::ros::graph::context::dds_context;
use grasp_pose_gen::ros::graph::qos::service_qos;
use grasp_pose_gen::ros::msgs::*;
use ros2_client::{Client, Context, Name, Node, NodeName, NodeOptions, ServiceMapping};

const CALL_TIMEOUT: Duration = Duration::from_secs(10);

fn plain_node(context: &Context, name: &str) -> Node {
    let options = NodeOptions::new().enable_rosout(false).start_parameter_services(false);
    context.new_node(NodeName::new("/", name).unwrap(), options).unwrap()
}

/// `~/generate_grasps` of the node `grasp_pose_gen` in the root namespace, resolved as the node
/// resolves its topic names (ros2-client's `Name` knows no `~`).
fn service_name() -> Name {
    let fqn = parse_ros_args(&["--ros-args".to_string()])
        .unwrap()
        .resolve_topic("~/generate_grasps")
        .unwrap();
    assert_eq!(fqn, "/grasp_pose_gen/generate_grasps");
    Name::parse(&fqn).unwrap()
}

/// What the test server answers: a response that shows what it received.
fn respond(req: &GenerateGraspsRequest) -> GenerateGraspsResponse {
    let objects = req
        .detections
        .detections
        .iter()
        .map(|d| HandGraspArray {
            header: req.detections.header.clone(),
            object_name: d.id.clone(),
            ..Default::default()
        })
        .collect();
    GenerateGraspsResponse {
        success: req.use_seed,
        message: format!(
            "{} samples, seed {}, in {:?}",
            req.num_samples, req.seed, req.target_frame
        ),
        grasps: DetectionGrasps {
            header: req.detections.header.clone(),
            model_id: "test".into(),
            objects,
            skipped: req.num_samples,
        },
    }
}

/// A node named `grasp_pose_gen` serving GenerateGrasps from a thread until dropped.
struct TestServer {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<u32>>,
    _node: Node,
}

impl TestServer {
    fn start(context: &Context) -> Self {
        let mut node = plain_node(context, "grasp_pose_gen");
        let server = node
            .create_server::<GenerateGraspsRequest, GenerateGraspsResponse>(
                ServiceMapping::Enhanced,
                &service_name(),
                &type_names::generate_grasps(),
                service_qos(),
                service_qos(),
            )
            .unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let flag = Arc::clone(&stop);
        let thread = std::thread::spawn(move || {
            let mut answered = 0;
            while !flag.load(Ordering::Relaxed) {
                match server.receive_request() {
                    Ok(Some((id, req))) => {
                        server.send_response(id, respond(&req)).unwrap();
                        answered += 1;
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(1)),
                    Err(e) => panic!("server: {e:?}"),
                }
            }
            answered
        });
        TestServer { stop, thread: Some(thread), _node: node }
    }

    /// Stops serving; returns how many requests were answered.
    fn stop(mut self) -> u32 {
        self.stop.store(true, Ordering::Relaxed);
        self.thread.take().unwrap().join().unwrap()
    }
}

/// A client node with its spinner running (the spinner delivers the match events that
/// `wait_for_service` waits for).
struct TestClient {
    client: Client<GenerateGraspsRequest, GenerateGraspsResponse>,
    node: Node,
    _spinner: JoinHandle<()>,
}

impl TestClient {
    fn new(context: &Context, name: &str) -> Self {
        let mut node = plain_node(context, name);
        let client = node
            .create_client::<GenerateGraspsRequest, GenerateGraspsResponse>(
                ServiceMapping::Enhanced,
                &service_name(),
                &type_names::generate_grasps(),
                service_qos(),
                service_qos(),
            )
            .unwrap();
        let spinner = node.spinner().unwrap();
        let spinner = std::thread::spawn(move || {
            let _ = futures::executor::block_on(spinner.spin());
        });
        TestClient { client, node, _spinner: spinner }
    }

    async fn call(&self, req: GenerateGraspsRequest) -> GenerateGraspsResponse {
        let call = async {
            self.client.wait_for_service(&self.node).await;
            self.client.async_call_service(req).await
        };
        tokio::time::timeout(CALL_TIMEOUT, call)
            .await
            .expect("an answer in time")
            .expect("a response")
    }
}

fn request(ids: &[&str], num_samples: u32, seed: u64) -> GenerateGraspsRequest {
    let header = Header { stamp: Time::new(1000, 5), frame_id: "camera_optical".into() };
    let detections = ids
        .iter()
        .map(|id| Detection3D {
            header: header.clone(),
            results: vec![ObjectHypothesisWithPose {
                hypothesis: ObjectHypothesis { class_id: "mug".into(), score: 0.7 },
                ..Default::default()
            }],
            bbox: BoundingBox3D {
                center: Pose::default(),
                size: Vector3 { x: 0.08, y: 0.1, z: 0.08 },
            },
            id: id.to_string(),
        })
        .collect();
    GenerateGraspsRequest {
        detections: Detection3DArray { header, detections },
        num_samples,
        use_seed: true,
        seed,
        target_frame: "base_link".into(),
        approach_direction: Vector3 { x: 0.0, y: 0.0, z: -1.0 },
        approach_max_angle: 60.0,
    }
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread().enable_time().build().unwrap()
}

#[test]
fn a_request_gets_its_response() {
    let server_context = dds_context(190, true).unwrap();
    let server = TestServer::start(&server_context);
    let client_context = dds_context(190, true).unwrap();
    let client = TestClient::new(&client_context, "service_client");
    let resp = runtime().block_on(client.call(request(&["d0", "d1"], 16, u64::MAX - 3)));
    assert!(resp.success);
    assert_eq!(resp.message, format!("16 samples, seed {}, in \"base_link\"", u64::MAX - 3));
    assert_eq!(
        resp.grasps.header,
        Header { stamp: Time::new(1000, 5), frame_id: "camera_optical".into() }
    );
    let names: Vec<&str> = resp.grasps.objects.iter().map(|o| o.object_name.as_str()).collect();
    assert_eq!(names, ["d0", "d1"]);
    assert_eq!(resp.grasps.skipped, 16);
    drop(client);
    assert_eq!(server.stop(), 1);
}

#[test]
fn several_clients_at_once_each_get_their_own_response() {
    let server_context = dds_context(191, true).unwrap();
    let server = TestServer::start(&server_context);
    // one participant per client, as separate processes have: the spinners of several nodes of one
    // context compete for the participant's match events, and `wait_for_service` may miss its own
    let contexts: Vec<Context> = (0..3).map(|_| dds_context(191, true).unwrap()).collect();
    let clients: Vec<TestClient> = contexts
        .iter()
        .enumerate()
        .map(|(k, c)| TestClient::new(c, &format!("client_{k}")))
        .collect();
    let responses = runtime().block_on(futures::future::join_all(
        clients
            .iter()
            .enumerate()
            .map(|(k, c)| c.call(request(&[&format!("object_{k}")], k as u32, k as u64))),
    ));
    for (k, resp) in responses.iter().enumerate() {
        assert_eq!(resp.grasps.objects[0].object_name, format!("object_{k}"));
        assert_eq!(resp.message, format!("{k} samples, seed {k}, in \"base_link\""));
    }
    drop(clients);
    assert_eq!(server.stop(), 3);
}
