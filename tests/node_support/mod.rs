//! Shared by the node's DDS tests: a synthetic model on disk, the node running in-process on its
//! own domain, and the library's client of it (`ros::client::NodeClient`).
#![allow(dead_code)]

use std::path::PathBuf;
use std::sync::OnceLock;
use std::thread::JoinHandle;

pub use grasp_pose_gen::ros::client::{example_pair, reliable, ClientTopics, NodeClient};
use grasp_pose_gen::ros::graph::args::parse_ros_args;

/// The tests' client: the one `bench-node` uses.
pub type TestClient = NodeClient;
use grasp_pose_gen::model_dir::synthetic::save_synthetic_model;
use grasp_pose_gen::ros::diagnostics::stats::Counters;
use grasp_pose_gen::ros::graph::NodeSetup;
use grasp_pose_gen::ros::msgs::*;
use grasp_pose_gen::ros::node::{load_model, run_node};
use ros2_client::{MessageTypeName, Name, Publisher, QosProfile, Subscription};
use serde::Serialize;

/// A synthetic model directory shared by every test (and every run: it is written once, under a
/// name that changes with the model format, through a rename so concurrent runs never see half a
/// model).
pub fn model_dir() -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = std::env::temp_dir().join("gpg_node_test_model_seed5_v1");
        if grasp_pose_gen::sampler::GraspModel::load(&dir).is_ok() {
            return dir;
        }
        let fresh =
            std::env::temp_dir().join(format!("gpg_node_test_model_{}", std::process::id()));
        save_synthetic_model(&fresh, 5).expect("cannot write the test model");
        let _ = std::fs::remove_dir_all(&dir);
        if std::fs::rename(&fresh, &dir).is_err() {
            // another run got there first
            let _ = std::fs::remove_dir_all(&fresh);
        }
        dir
    })
    .clone()
}

/// The node, running in a thread of this process.
pub struct RunningNode {
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<JoinHandle<anyhow::Result<Counters>>>,
    pub setup: NodeSetup,
}

impl RunningNode {
    /// Stops the node and returns its counters.
    pub fn stop(mut self) -> Counters {
        self.stop.take().map(|s| s.send(()));
        let result =
            self.thread.take().expect("joined once").join().expect("the node thread panicked");
        result.expect("the node failed")
    }
}

impl Drop for RunningNode {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
    }
}

/// Starts the node with `--ros-args` followed by `ros_args` (the model and `stats_period:=0` are
/// set first, so the arguments may override them).
pub fn start_node(domain: u16, ros_args: &[&str]) -> RunningNode {
    let mut args = vec![
        "--ros-args".to_string(),
        "-p".into(),
        format!("model_path:={}", model_dir().display()),
    ];
    args.extend(["-p".to_string(), "stats_period:=0".to_string()]);
    args.extend(ros_args.iter().map(|s| s.to_string()));
    let ros = parse_ros_args(&args).expect("test arguments parse");
    let mut setup = NodeSetup::from_args(&ros, domain).expect("test arguments resolve");
    // tests talk over loopback only: nothing they send may leave the machine
    setup.localhost_only = true;
    grasp_pose_gen::ros::diagnostics::logging::init(setup.params.log_level);
    let model = load_model(&setup.params).expect("the test model loads");
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let s = setup.clone();
    let thread = std::thread::spawn(move || {
        run_node(&s, model, async move {
            let _ = rx.await;
        })
    });
    RunningNode { stop: Some(tx), thread: Some(thread), setup }
}

/// A client of the node on `domain` (reliable, deep enough for every test), markers included.
pub fn test_client(domain: u16) -> TestClient {
    client_on(domain, &ClientTopics::in_namespace("/"), reliable(1000))
}

pub fn client_on(domain: u16, topics: &ClientTopics, qos: QosProfile) -> TestClient {
    NodeClient::new(domain, topics, qos.clone(), qos, true).expect("the test client starts")
}

/// Probes until the node answers, so that discovery is complete both ways before a test begins;
/// the number of probes sent. Test stamps must be later than [`PROBE_LIMIT`] seconds.
pub fn warm_up(client: &TestClient) -> u32 {
    client.warm_up(|t| (good_pose(t), good_box(t))).expect("the node answers a probe")
}

pub fn markers_of(client: &TestClient) -> &Subscription<MarkerArray> {
    client.markers.as_ref().expect("test clients read the markers")
}

/// The first stamp a test may use.
pub const FIRST_STAMP: i32 = 1000;

pub const CENTRE: [f64; 3] = [0.05, -0.02, -0.5];

pub fn good_pose(stamp: Time) -> PoseStamped {
    pose_at(CENTRE, [0.2, -0.4, 0.1], stamp, "camera")
}

pub fn pose_at(centre: [f64; 3], axis_angle: [f32; 3], stamp: Time, frame: &str) -> PoseStamped {
    example_pair(centre, axis_angle, stamp, frame).0
}

pub fn good_box(stamp: Time) -> ObjectBox {
    box_at(CENTRE, stamp, "camera")
}

/// A 10 x 6 x 4 cm axis-aligned box around `centre`.
pub fn box_at(centre: [f64; 3], stamp: Time, frame: &str) -> ObjectBox {
    example_pair(centre, [0.0; 3], stamp, frame).1
}

pub fn stamp(sec: i32) -> Time {
    Time::new(sec, 0)
}

/// A message of another layout published under a real type name, to make undecodable samples.
#[derive(Debug, Serialize)]
pub struct Truncated {
    pub stamp_sec: i32,
}

pub fn raw_publisher<M: Serialize>(
    client: &mut TestClient,
    name: &str,
    t: MessageTypeName,
) -> Publisher<M> {
    let qos = reliable(1000);
    let tp = client.node.create_topic(&Name::parse(name).unwrap(), t, &qos).unwrap();
    client.node.create_publisher(&tp, Some(qos)).unwrap()
}
