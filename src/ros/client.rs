//! A DDS client of the node, in Rust: it publishes object/pose + object/box pairs and takes
//! grasp/hands (and grasp/markers). `bench-node` and the Rust node tests talk to the node
//! through it, as a perception stack and a planner would.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use ros2_client::qos::{History, WhenFull};
use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, Publisher, QosProfile,
    Subscription,
};

use super::graph::context::dds_context;
use super::msgs::{
    type_names, HandGraspArray, Header, MarkerArray, ObjectBox, Point, Pose, PoseStamped,
    Quaternion, Time,
};
use crate::geometry::{axis_angle_to_quaternion, corner_sign};

/// Why the client could not be made or could not send.
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("DDS: {0}")]
    Dds(String),
    #[error("the node answered none of {0} probe pairs: discovery failed")]
    NoAnswer(u32),
}

fn dds(e: impl std::fmt::Debug) -> ClientError {
    ClientError::Dds(format!("{e:?}"))
}

/// The four topics, fully qualified.
#[derive(Debug, Clone)]
pub struct ClientTopics {
    pub pose: String,
    pub boxes: String,
    pub hands: String,
    pub markers: String,
}

impl ClientTopics {
    /// The node's topics under `namespace` (`/` for the root).
    pub fn in_namespace(namespace: &str) -> ClientTopics {
        let ns = namespace.trim_end_matches('/');
        ClientTopics {
            pose: format!("{ns}/object/pose"),
            boxes: format!("{ns}/object/box"),
            hands: format!("{ns}/grasp/hands"),
            markers: format!("{ns}/grasp/markers"),
        }
    }
}

/// rclpy's default profile: reliable, volatile, keep last `depth`.
pub fn reliable(depth: usize) -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::DEFAULT)
        .history(History::KeepLast { depth })
}

/// The example object every benchmark and test pair shows: a 10 x 6 x 4 cm box at `centre`,
/// axis-aligned, with its pose turned by `axis_angle` (the box does not turn with it: the model
/// reads the two apart), corners in HO-3D order.
pub fn example_pair(
    centre: [f64; 3],
    axis_angle: [f32; 3],
    stamp: Time,
    frame: &str,
) -> (PoseStamped, ObjectBox) {
    let q = axis_angle_to_quaternion(axis_angle);
    let header = Header { stamp, frame_id: frame.into() };
    let pose = PoseStamped {
        header: header.clone(),
        pose: Pose {
            position: Point { x: centre[0], y: centre[1], z: centre[2] },
            orientation: Quaternion { x: q[0], y: q[1], z: q[2], w: q[3] },
        },
    };
    const HALF: [f64; 3] = [0.05, 0.03, 0.02];
    let corner = |k: usize, i: usize| centre[i] + corner_sign(k, i) * HALF[i];
    let corners =
        std::array::from_fn(|k| Point { x: corner(k, 0), y: corner(k, 1), z: corner(k, 2) });
    (pose, ObjectBox { header, object_name: "006_mustard_bottle".into(), corners })
}

fn client_node(domain: u16, name: &str) -> Result<(Context, Node), ClientError> {
    let context = dds_context(domain, true).map_err(dds)?;
    let options = NodeOptions::new().enable_rosout(false).start_parameter_services(false);
    let node = context.new_node(NodeName::new("/", name).map_err(dds)?, options).map_err(dds)?;
    Ok((context, node))
}

fn topic(
    node: &Node,
    name: &str,
    t: MessageTypeName,
    qos: &QosProfile,
) -> Result<rustdds::Topic, ClientError> {
    node.create_topic(&Name::parse(name).map_err(dds)?, t, qos).map_err(dds)
}

/// Probe pairs are stamped 1 s, 2 s, ... up to this many seconds; later stamps are the caller's.
pub const PROBE_LIMIT: u32 = 60;

pub struct NodeClient {
    pub pose: Publisher<PoseStamped>,
    pub boxes: Publisher<ObjectBox>,
    pub hands: Subscription<HandGraspArray>,
    /// `None` when the client was made without it (or a caller took it to read it elsewhere).
    pub markers: Option<Subscription<MarkerArray>>,
    pub node: Node,
    _context: Context,
}

impl NodeClient {
    /// A client on `domain`, loopback only. Inputs are published with `input_qos`; the outputs
    /// are read with `output_qos`; grasp/markers only when `markers`.
    pub fn new(
        domain: u16,
        topics: &ClientTopics,
        input_qos: QosProfile,
        output_qos: QosProfile,
        markers: bool,
    ) -> Result<NodeClient, ClientError> {
        let (context, mut node) = client_node(domain, "grasp_client")?;
        let pose_t = topic(&node, &topics.pose, type_names::pose_stamped(), &input_qos)?;
        let box_t = topic(&node, &topics.boxes, type_names::object_box(), &input_qos)?;
        let hands_t = topic(&node, &topics.hands, type_names::hand_grasp_array(), &output_qos)?;
        let markers = match markers {
            true => {
                let t = topic(&node, &topics.markers, type_names::marker_array(), &output_qos)?;
                Some(node.create_subscription(&t, Some(output_qos.clone())).map_err(dds)?)
            }
            false => None,
        };
        Ok(NodeClient {
            pose: node.create_publisher(&pose_t, Some(input_qos.clone())).map_err(dds)?,
            boxes: node.create_publisher(&box_t, Some(input_qos)).map_err(dds)?,
            hands: node.create_subscription(&hands_t, Some(output_qos)).map_err(dds)?,
            markers,
            node,
            _context: context,
        })
    }

    /// Publishes a pair: the pose, then the box.
    pub fn send(&self, pose: &PoseStamped, b: &ObjectBox) -> Result<(), ClientError> {
        self.pose.publish(pose.clone()).map_err(dds)?;
        self.boxes.publish(b.clone()).map_err(dds)
    }

    /// Every HandGraspArray received until `quiet` passes without one (or `limit` overall).
    pub fn collect_hands(&self, quiet: Duration, limit: Duration) -> Vec<HandGraspArray> {
        let start = Instant::now();
        let mut last = Instant::now();
        let mut out = Vec::new();
        while last.elapsed() < quiet && start.elapsed() < limit {
            match self.hands.take() {
                Ok(Some((m, _))) => {
                    out.push(m);
                    last = Instant::now();
                }
                _ => std::thread::sleep(Duration::from_micros(200)),
            }
        }
        out
    }

    /// The answer for `stamp`, skipping others, or None after `timeout`.
    pub fn wait_for(&self, stamp: Time, timeout: Duration) -> Option<HandGraspArray> {
        take_answer(&self.hands, timeout, |m| m.header.stamp == stamp)
    }

    /// The MarkerArray drawn for `stamp`, skipping others, or None after `timeout` (or without markers).
    pub fn wait_for_markers(&self, stamp: Time, timeout: Duration) -> Option<MarkerArray> {
        take_answer(self.markers.as_ref()?, timeout, |m| {
            m.markers.first().is_some_and(|k| k.header.stamp == stamp)
        })
    }

    /// Sends `probe(stamp)` pairs at stamps 1 s, 2 s, ... until one is answered, so that discovery
    /// is complete both ways; answers to earlier probes still on their way are discarded. Returns
    /// the number of probes sent.
    pub fn warm_up(
        &self,
        probe: impl Fn(Time) -> (PoseStamped, ObjectBox),
    ) -> Result<u32, ClientError> {
        for k in 1..=PROBE_LIMIT {
            let t = Time::new(k as i32, 0);
            let (pose, b) = probe(t);
            self.send(&pose, &b)?;
            if self.wait_for(t, Duration::from_millis(250)).is_some() {
                self.collect_hands(Duration::from_millis(100), Duration::from_secs(1));
                return Ok(k);
            }
        }
        Err(ClientError::NoAnswer(PROBE_LIMIT))
    }
}

/// Takes samples of `sub` until one is `wanted` (the others are dropped), or None after `timeout`.
pub fn take_answer<M: serde::de::DeserializeOwned + 'static>(
    sub: &Subscription<M>,
    timeout: Duration,
    wanted: impl Fn(&M) -> bool,
) -> Option<M> {
    let start = Instant::now();
    while start.elapsed() < timeout {
        match sub.take() {
            Ok(Some((m, _))) if wanted(&m) => return Some(m),
            Ok(Some(_)) => {}
            _ => std::thread::sleep(Duration::from_micros(200)),
        }
    }
    None
}

/// Takes and counts every sample of a subscription on a thread of its own, as a visualiser or a
/// monitoring tool reads a topic, until dropped.
pub struct Drain {
    seen: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drain {
    pub fn start<M>(sub: Subscription<M>) -> Drain
    where
        M: serde::de::DeserializeOwned + 'static,
        Subscription<M>: Send,
    {
        let (seen, stop) = (Arc::new(AtomicU64::new(0)), Arc::new(AtomicBool::new(false)));
        let thread = {
            let (seen, stop) = (Arc::clone(&seen), Arc::clone(&stop));
            std::thread::spawn(move || {
                while !stop.load(Ordering::Relaxed) {
                    match sub.take() {
                        Ok(Some(_)) => {
                            seen.fetch_add(1, Ordering::Relaxed);
                        }
                        _ => std::thread::sleep(Duration::from_millis(1)),
                    }
                }
            })
        };
        Drain { seen, stop, thread: Some(thread) }
    }

    /// Samples taken so far.
    pub fn seen(&self) -> u64 {
        self.seen.load(Ordering::Relaxed)
    }
}

impl Drop for Drain {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Another reader of the node's outputs beside a client: a node of its own whose grasp/hands and
/// grasp/markers subscriptions (with `qos`) are drained as a monitoring tool would.
pub struct OutputWatcher {
    pub hands: Drain,
    pub markers: Drain,
    _node: Node,
    _context: Context,
}

impl OutputWatcher {
    pub fn new(
        domain: u16,
        topics: &ClientTopics,
        qos: QosProfile,
    ) -> Result<OutputWatcher, ClientError> {
        let (context, mut node) = client_node(domain, "grasp_watcher")?;
        let hands_t = topic(&node, &topics.hands, type_names::hand_grasp_array(), &qos)?;
        let markers_t = topic(&node, &topics.markers, type_names::marker_array(), &qos)?;
        let hands: Subscription<HandGraspArray> =
            node.create_subscription(&hands_t, Some(qos.clone())).map_err(dds)?;
        let markers: Subscription<MarkerArray> =
            node.create_subscription(&markers_t, Some(qos)).map_err(dds)?;
        Ok(OutputWatcher {
            hands: Drain::start(hands),
            markers: Drain::start(markers),
            _node: node,
            _context: context,
        })
    }
}
