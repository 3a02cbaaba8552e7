//! The running node: DDS entities, the receive loop (`intake`: decode, validate, pair, wait for
//! TF) and the decode worker (generate, judge, select, publish or respond).
//!
//! The receive loop never blocks on the model: it hands each good input to a worker thread through
//! a bounded queue, so DDS samples are always taken promptly and every drop is one we count. The
//! worker decodes one input at a time, all its objects as one batch.

use std::future::Future;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context as _, Result};
use futures::{FutureExt, StreamExt};
use ros2_client::qos::{Durability, History, Reliability, WhenFull};
use ros2_client::{
    Context, MessageTypeName, Name, NodeName, NodeOptions, Publisher, QosProfile, RmwRequestId,
    RosoutRaw, ServiceMapping,
};
use tracing::{error, info, warn};

use super::answer::{
    all_gripper_poses, answer_objects, detection_answer, markers, pair_answer, AnswerSettings,
    MarkerThrottle,
};
use super::args::RosArgs;
use super::intake::{failure, held_back, Intake, Job, JobQueue, Reply, Responses, Undecodable};
use super::logging::{self, WarnLimiter};
use super::msgs::{
    type_names, Detection3DArray, DetectionGrasps, GenerateGraspsRequest, GenerateGraspsResponse,
    HandGraspArray, MarkerArray, ObjectBox, PoseArray, PoseStamped, TFMessage,
};
use super::parameter_services::ParameterServices;
use super::params::{Choice, NodeParams, QosReliability};
use super::reader_mix::{DiscoveredReader, ReaderMix, TopicReaders};
use super::stats::{stats_line, Counters, PeriodTimings};
use super::tf::TfTopic;
use crate::gripper::GripperParams;
use crate::model::kernels::Scratch;
use crate::quality::ranking::ApproachCone;
use crate::sampler::GraspModel;

/// The topics, relative to the node's namespace before remapping.
pub const POSE_TOPIC: &str = "object/pose";
pub const BOX_TOPIC: &str = "object/box";
pub const HANDS_TOPIC: &str = "grasp/hands";
pub const MARKERS_TOPIC: &str = "grasp/markers";
pub const DETECTIONS_TOPIC: &str = "object/detections";
pub const DETECTION_GRASPS_TOPIC: &str = "grasp/detection_grasps";
pub const GRIPPER_POSES_TOPIC: &str = "grasp/gripper_poses";
pub const SERVICE_NAME: &str = "~/generate_grasps";
/// tf2_ros's topics; absolute, so a namespace does not move them.
pub const TF_TOPIC: &str = "/tf";
pub const TF_STATIC_TOPIC: &str = "/tf_static";
/// tf2_ros's listener depth for both TF topics.
const TF_DEPTH: usize = 100;

/// How often queued messages are checked against `sync_timeout`.
const EXPIRY_TICK: Duration = Duration::from_millis(20);
/// How often the output topics' discovered readers are looked at (see `reader_mix`).
const READER_CHECK_PERIOD: Duration = Duration::from_secs(1);
/// At most one warning per topic and reason per this long.
pub(crate) const WARN_INTERVAL: Duration = Duration::from_secs(2);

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
    pub rosout: bool,
    pub domain_id: u16,
    /// DDS discovery and multicast on the loopback interface only (ROS_AUTOMATIC_DISCOVERY_RANGE).
    pub localhost_only: bool,
}

impl NodeSetup {
    /// Resolves the command line; `domain_id` as ROS_DOMAIN_ID gives it.
    pub fn from_args(args: &RosArgs, domain_id: u16) -> Result<NodeSetup> {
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

/// Whether discovery must stay on this machine, as ROS 2 Jazzy reads it: ROS_AUTOMATIC_DISCOVERY_RANGE
/// LOCALHOST or OFF, or the older ROS_LOCALHOST_ONLY=1. Unset means the whole subnet, as in ROS 2.
pub fn localhost_only_from_env() -> bool {
    let range = std::env::var("ROS_AUTOMATIC_DISCOVERY_RANGE").unwrap_or_default();
    matches!(range.trim().to_ascii_uppercase().as_str(), "LOCALHOST" | "OFF")
        || std::env::var("ROS_LOCALHOST_ONLY").is_ok_and(|v| v.trim() == "1")
}

/// A DDS context on `domain_id`. With `localhost_only`, RustDDS joins multicast, sends multicast
/// and advertises locators on the loopback interface alone, so nothing leaves the machine.
pub fn dds_context(domain_id: u16, localhost_only: bool) -> Result<Context> {
    let mut builder = rustdds::DomainParticipantBuilder::new(domain_id);
    if localhost_only {
        builder = builder.with_only_networks([std::net::Ipv4Addr::LOCALHOST]);
    }
    let participant = builder
        .build()
        .map_err(|e| anyhow!("cannot create the DDS participant on domain {domain_id}: {e:?}"))?;
    Context::from_domain_participant(participant)
        .map_err(|e| anyhow!("cannot create the ROS 2 context on domain {domain_id}: {e:?}"))
}

/// The domain id from ROS_DOMAIN_ID (0 when unset), as every ROS 2 node reads it.
pub fn domain_id_from_env() -> Result<u16> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(s) if s.trim().is_empty() => Ok(0),
        Ok(s) => match s.trim().parse::<u16>() {
            Ok(d) if d <= 232 => Ok(d),
            _ => Err(anyhow!("ROS_DOMAIN_ID={s:?} is not a domain id from 0 to 232")),
        },
    }
}

/// The QoS of every topic of the node: `qos_reliability`, volatile, keep last `qos_depth`
/// (rclpy's default profile when the parameters keep their defaults).
pub fn topic_qos(p: &NodeParams) -> QosProfile {
    let reliability = match p.qos_reliability {
        QosReliability::Reliable => Reliability::Reliable { when_full: WhenFull::DEFAULT },
        QosReliability::BestEffort => Reliability::BestEffort,
    };
    QosProfile::publisher_default()
        .reliability(reliability)
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: p.qos_depth })
}

/// Loads the model named by the parameters; the error names the file and what was wrong.
pub fn load_model(p: &NodeParams) -> Result<GraspModel> {
    GraspModel::load(&p.model_path).map_err(|e| anyhow!("cannot load the model: {e}"))
}

/// Runs the node until `shutdown` resolves, and returns its counters.
pub fn run_node(
    setup: &NodeSetup,
    model: GraspModel,
    shutdown: impl Future<Output = ()>,
) -> Result<Counters> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    runtime.block_on(serve(setup, model, shutdown))
}

/// The settings every answer starts from, checked against the model: a bad combination (a
/// positive min_score without a calibration, a bad cone or gripper) stops the start-up.
pub fn answer_settings(p: &NodeParams, model: &GraspModel) -> Result<AnswerSettings> {
    let settings = AnswerSettings {
        num_samples: p.num_samples,
        oversample: p.oversample,
        seed: p.seed,
        convention: p.input_convention,
        mano_betas: p.mano_betas,
        rank: p.rank,
        min_score: p.min_score,
        cone: ApproachCone::new(p.approach_direction, p.approach_max_angle)?,
        refine_steps: p.refine_steps,
        gripper: GripperParams::new(
            p.gripper_max_width,
            p.gripper_tcp_offset,
            p.pregrasp_distance,
        )?,
        drop_infeasible: p.drop_infeasible,
    };
    settings.check(model)?;
    Ok(settings)
}

/// Everything the receive loop and the worker both update.
#[derive(Default)]
pub(crate) struct Shared {
    pub counters: Counters,
    pub timings: PeriodTimings,
}

pub(crate) type SharedStats = Arc<Mutex<Shared>>;

pub(crate) fn lock(s: &SharedStats) -> std::sync::MutexGuard<'_, Shared> {
    // a panic elsewhere must not stop the counting
    s.lock().unwrap_or_else(|e| e.into_inner())
}

async fn serve(
    setup: &NodeSetup,
    model: GraspModel,
    shutdown: impl Future<Output = ()>,
) -> Result<Counters> {
    let p = &setup.params;
    let settings = Arc::new(answer_settings(p, &model)?);
    let context = dds_context(setup.domain_id, setup.localhost_only)?;
    let node_name =
        NodeName::new(&setup.namespace, &setup.node_name).map_err(|e| anyhow!("node name: {e}"))?;
    let mut node = context
        .new_node(node_name.clone(), node_options(setup))
        .map_err(|e| anyhow!("cannot create the node: {e}"))?;
    let _rosout = setup.rosout.then(|| {
        logging::register_rosout(node.rosout_writer(), logging::logger_name(&setup.node_fqn()))
    });
    let spinner = node.spinner().map_err(|e| anyhow!("cannot start the node's spinner: {e:?}"))?;
    let parameters = ParameterServices::new(&mut node, &setup.node_fqn(), p.to_ros_parameters())?;

    let qos = topic_qos(p);
    let dds = |e| anyhow!("DDS: {e:?}");
    let subscribe = |node: &mut ros2_client::Node,
                     fqn: &str,
                     type_name: MessageTypeName,
                     qos: &QosProfile|
     -> Result<rustdds::Topic> { node_topic(node, fqn, type_name, qos) };
    let pose_topic = subscribe(&mut node, &setup.pose_topic, type_names::pose_stamped(), &qos)?;
    let box_topic = subscribe(&mut node, &setup.box_topic, type_names::object_box(), &qos)?;
    let detections_topic =
        subscribe(&mut node, &setup.detections_topic, type_names::detection_3d_array(), &qos)?;
    let (tf_qos, tf_static_qos) = tf_qos();
    let tf_topic = subscribe(&mut node, TF_TOPIC, type_names::tf_message(), &tf_qos)?;
    let tf_static_topic =
        subscribe(&mut node, TF_STATIC_TOPIC, type_names::tf_message(), &tf_static_qos)?;
    let output = |fqn: &str, type_name| {
        output_topic(&context, &node_name, fqn, type_name, &qos, p.output_max_samples)
    };
    let hands_topic = output(&setup.hands_topic, type_names::hand_grasp_array())?;
    let detection_grasps_topic =
        output(&setup.detection_grasps_topic, type_names::detection_grasps())?;
    let gripper_poses_topic = output(&setup.gripper_poses_topic, type_names::pose_array())?;
    let markers_topic = output(&setup.markers_topic, type_names::marker_array())?;
    let pose_sub =
        node.create_subscription::<PoseStamped>(&pose_topic, Some(qos.clone())).map_err(dds)?;
    let box_sub =
        node.create_subscription::<ObjectBox>(&box_topic, Some(qos.clone())).map_err(dds)?;
    let detections_sub = node
        .create_subscription::<Detection3DArray>(&detections_topic, Some(qos.clone()))
        .map_err(dds)?;
    let tf_sub = node.create_subscription::<TFMessage>(&tf_topic, Some(tf_qos)).map_err(dds)?;
    let tf_static_sub = node
        .create_subscription::<TFMessage>(&tf_static_topic, Some(tf_static_qos))
        .map_err(dds)?;
    let service = Name::parse(&setup.service_name)
        .map_err(|e| anyhow!("service {}: {e}", setup.service_name))?;
    let server = node
        .create_server::<GenerateGraspsRequest, GenerateGraspsResponse>(
            ServiceMapping::Enhanced,
            &service,
            &type_names::generate_grasps(),
            service_qos(),
            service_qos(),
        )
        .map_err(|e| anyhow!("service {}: {e:?}", setup.service_name))?;
    let outputs = Outputs {
        hands: node
            .create_publisher::<HandGraspArray>(&hands_topic, Some(qos.clone()))
            .map_err(dds)?,
        detection_grasps: node
            .create_publisher::<DetectionGrasps>(&detection_grasps_topic, Some(qos.clone()))
            .map_err(dds)?,
        gripper_poses: node
            .create_publisher::<PoseArray>(&gripper_poses_topic, Some(qos.clone()))
            .map_err(dds)?,
        markers: node
            .create_publisher::<MarkerArray>(&markers_topic, Some(qos.clone()))
            .map_err(dds)?,
        markers_readers: TopicReaders::new(&setup.markers_topic),
        context: context.clone(),
        hands_topic: setup.hands_topic.clone(),
        tcp_offset: p.gripper_tcp_offset,
    };

    announce(setup, &model);
    let stats: SharedStats = Arc::default();
    let queue = Arc::new(JobQueue::new(p.queue_size));
    let (responses, mut response_rx) =
        tokio::sync::mpsc::unbounded_channel::<(RmwRequestId, GenerateGraspsResponse)>();
    let throttle = MarkerThrottle::new(p.markers_max_rate);
    let mut intake = Intake::new(
        setup,
        settings,
        Arc::clone(&queue),
        Arc::clone(&stats),
        responses.clone(),
        model.model_id(),
    );
    let worker = {
        let (queue, stats, decode_threads) =
            (Arc::clone(&queue), Arc::clone(&stats), p.decode_threads);
        std::thread::Builder::new()
            .name("grasp_decoder".into())
            .spawn(move || {
                decode_worker(
                    model,
                    Scratch::with_threads(decode_threads),
                    throttle,
                    queue,
                    outputs,
                    responses,
                    stats,
                )
            })
            .context("cannot start the decoder thread")?
    };

    let pose_stream = pose_sub.async_stream();
    let box_stream = box_sub.async_stream();
    let detections_stream = detections_sub.async_stream();
    let tf_stream = tf_sub.async_stream();
    let tf_static_stream = tf_static_sub.async_stream();
    let requests = server.receive_request_stream();
    futures::pin_mut!(
        pose_stream,
        box_stream,
        detections_stream,
        tf_stream,
        tf_static_stream,
        requests,
        shutdown
    );
    let spin = spinner.spin().fuse();
    let parameter_services = parameters.serve().fuse();
    futures::pin_mut!(spin, parameter_services);
    let mut tick = tokio::time::interval(EXPIRY_TICK);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last_stats = Instant::now();
    let mut reader_mix = ReaderMix::new(
        [
            &setup.hands_topic,
            &setup.detection_grasps_topic,
            &setup.gripper_poses_topic,
            &setup.markers_topic,
        ]
        .map(String::as_str),
    );
    let mut last_reader_check = Instant::now();
    let text = |e: ros2_client::ReadError| Undecodable(format!("{e:?}"));
    loop {
        tokio::select! {
            _ = &mut shutdown => break,
            r = &mut spin => {
                // discovery bookkeeping stops; topics keep working
                error!("the node's spinner stopped: {r:?}");
            }
            _ = &mut parameter_services => error!("the parameter services stopped; topics keep working"),
            Some(m) = pose_stream.next() => intake.pose(m.map(|(msg, _)| msg).map_err(text), Instant::now()),
            Some(m) = box_stream.next() => intake.boxed(m.map(|(msg, _)| msg).map_err(text), Instant::now()),
            Some(m) = detections_stream.next() => intake.detections(m.map(|(msg, _)| msg).map_err(text), Instant::now()),
            Some(m) = tf_stream.next() => intake.tf(m.map(|(msg, _)| msg).map_err(text), TfTopic::Dynamic, Instant::now()),
            Some(m) = tf_static_stream.next() => intake.tf(m.map(|(msg, _)| msg).map_err(text), TfTopic::Static, Instant::now()),
            Some(r) = requests.next() => match r {
                Ok((id, req)) => intake.service(id, req, Instant::now()),
                Err(e) => warn!("{}: cannot read a request: {e:?}", setup.service_name),
            },
            Some((id, resp)) = response_rx.recv() => {
                if let Err(e) = server.send_response(id, resp) {
                    warn!("{}: cannot send a response: {e:?}", setup.service_name);
                }
            }
            _ = tick.tick() => {
                let now = Instant::now();
                intake.expire(now);
                if now.duration_since(last_reader_check) >= READER_CHECK_PERIOD {
                    last_reader_check = now;
                    warn_of_mixed_readers(&context, &mut reader_mix, p.output_max_samples);
                }
                if p.stats_period > 0.0 && now.duration_since(last_stats).as_secs_f64() >= p.stats_period {
                    last_stats = now;
                    log_stats(&stats);
                }
            }
        }
    }
    info!("shutting down");
    queue.close();
    worker.join().map_err(|_| anyhow!("the decoder thread panicked"))?;
    while let Ok((id, resp)) = response_rx.try_recv() {
        let _ = server.send_response(id, resp);
    }
    log_stats(&stats);
    let counters = lock(&stats).counters.clone();
    drop(intake);
    // the node tells its spinner to stop when dropped, so it goes before the spinner does
    drop(node);
    Ok(counters)
}

/// Logs once per output topic that reliable and best-effort subscribers read at once, and what it
/// costs (`reader_mix`).
fn warn_of_mixed_readers(context: &Context, mix: &mut ReaderMix, output_max_samples: usize) {
    for topic in mix.newly_mixed(&discovered_readers(context)) {
        warn!(
            "{topic}: reliable and best-effort subscribers at once; the writer then keeps up to output_max_samples ({output_max_samples}) answers more, since a best-effort reader never acknowledges (memory, not answers, is what it costs)"
        );
    }
}

/// Every reader discovery knows of, on any topic.
fn discovered_readers(context: &Context) -> Vec<DiscoveredReader> {
    context
        .domain_participant()
        .discovered_readers()
        .iter()
        .map(|d| DiscoveredReader {
            dds_topic: d.subscription_topic_data.topic_name().clone(),
            // a reader that announces no reliability is best effort, the DDS default for readers
            reliable: matches!(
                d.subscription_topic_data.qos().reliability(),
                Some(rustdds::policy::Reliability::Reliable { .. })
            ),
        })
        .collect()
}

/// tf2_ros's listener QoS: `/tf` reliable and volatile, `/tf_static` reliable and transient-local
/// (late joiners get the static transforms published before they started), both keep last 100.
fn tf_qos() -> (QosProfile, QosProfile) {
    let base = QosProfile::publisher_default()
        .reliability(Reliability::Reliable { when_full: WhenFull::DEFAULT })
        .history(History::KeepLast { depth: TF_DEPTH });
    (base.clone().durability(Durability::Volatile), base.durability(Durability::TransientLocal))
}

/// rclpy's default service QoS (`qos_profile_services_default`): reliable, volatile, keep last 10.
/// The node's generate_grasps server uses it, and so do the tests' clients.
pub fn service_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability(Reliability::Reliable { when_full: WhenFull::DEFAULT })
        .durability(Durability::Volatile)
        .history(History::KeepLast { depth: 10 })
}

fn node_options(setup: &NodeSetup) -> NodeOptions {
    // the parameter services are ours (`parameter_services`): they describe each parameter
    NodeOptions::new().enable_rosout(setup.rosout).start_parameter_services(false)
}

fn node_topic(
    node: &ros2_client::Node,
    fqn: &str,
    type_name: MessageTypeName,
    qos: &QosProfile,
) -> Result<rustdds::Topic> {
    let name = Name::parse(fqn).map_err(|e| anyhow!("topic {fqn}: {e}"))?;
    node.create_topic(&name, type_name, qos).map_err(|e| anyhow!("topic {fqn}: {e:?}"))
}

/// An output topic whose writers keep at most `max_samples` samples (DDS resource limits; see the
/// output_max_samples parameter). RustDDS's reliable writer frees acknowledged samples only in a
/// clean-up every 6 s, and that clean-up counts best-effort readers, which never acknowledge, so a
/// best-effort reader beside a reliable one would make it keep everything up to its default cap
/// of 8192 samples. With the limit on the topic, the writer the node creates on it inherits it
/// (writer QoS = publisher's, modified by the topic's, modified by the profile, which sets no
/// resource limits), and it stays one of the node's publishers in the ROS graph.
fn output_topic(
    context: &Context,
    node_name: &NodeName,
    fqn: &str,
    type_name: MessageTypeName,
    qos: &QosProfile,
    max_samples: usize,
) -> Result<rustdds::Topic> {
    let name = Name::parse(fqn).map_err(|e| anyhow!("topic {fqn}: {e}"))?;
    let max = max_samples.min(i32::MAX as usize) as i32;
    let limits = rustdds::QosPolicyBuilder::new()
        .resource_limits(rustdds::policy::ResourceLimits {
            max_samples: max,
            max_instances: 1,
            max_samples_per_instance: max,
        })
        .build();
    let policies = rustdds::QosPolicies::from(qos).modify_by(&limits);
    let dds_name = name.to_dds_name("rt", node_name, "");
    context
        .domain_participant()
        .create_topic(dds_name, type_name.dds_msg_type(), &policies, rustdds::TopicKind::NoKey)
        .map_err(|e| anyhow!("topic {fqn}: {e:?}"))
}

fn announce(setup: &NodeSetup, model: &GraspModel) {
    let p = &setup.params;
    let pairing = if p.sync_slop > 0.0 {
        format!("stamps within {} s", p.sync_slop)
    } else {
        "exact stamps".into()
    };
    info!(
        "{} on domain {}: model {} ({}, latent {}, latents from {}, {} kernel on {} threads) from {}; {} samples per input, seed {}, {} convention",
        setup.node_fqn(),
        setup.domain_id,
        model.model_id(),
        model.config().arch.name,
        model.latent_dim(),
        model.latent_source(),
        model.kernel_name(),
        p.decode_threads,
        p.model_path.display(),
        p.num_samples,
        p.seed,
        p.input_convention.name()
    );
    info!(
        "pairing {} + {} by {pairing} (timeout {} s, queues of {}), and {}; serving {}; publishing {}, {}, {} and {}; QoS {} depth {}",
        setup.pose_topic,
        setup.box_topic,
        p.sync_timeout,
        p.queue_size,
        setup.detections_topic,
        setup.service_name,
        setup.hands_topic,
        setup.detection_grasps_topic,
        setup.gripper_poses_topic,
        setup.markers_topic,
        p.qos_reliability.name(),
        p.qos_depth
    );
    let ranking = match model.quality_calibration() {
        Some(_) if p.rank => "ranked best first by score",
        Some(_) => "in draw order (rank false)",
        None => "in draw order, unscored (the model has no quality calibration)",
    };
    let frame = if p.target_frame.is_empty() {
        "the input's frame".to_string()
    } else {
        format!("{} (transform timeout {} s)", p.target_frame, p.transform_timeout)
    };
    info!(
        "grasps {ranking}, min_score {}, refine_steps {}; answers in {frame}",
        p.min_score, p.refine_steps
    );
}

fn log_stats(stats: &SharedStats) {
    let mut s = lock(stats);
    info!("{}", stats_line(&s.counters, &s.timings));
    s.timings.clear();
}

struct Outputs {
    hands: Publisher<HandGraspArray>,
    detection_grasps: Publisher<DetectionGrasps>,
    gripper_poses: Publisher<PoseArray>,
    markers: Publisher<MarkerArray>,
    /// Markers are drawn only while someone reads them (RViz is often closed on a robot).
    markers_readers: TopicReaders,
    /// For discovery's list of readers.
    context: Context,
    hands_topic: String,
    tcp_offset: f64,
}

fn decode_worker(
    model: GraspModel,
    mut shared: Scratch,
    mut throttle: MarkerThrottle,
    queue: Arc<JobQueue>,
    mut out: Outputs,
    responses: Responses,
    stats: SharedStats,
) {
    let mut warnings = WarnLimiter::new(WARN_INTERVAL);
    let mut solo = Scratch::default();
    while let Some(job) = queue.pop() {
        let Job { request, placement, settings, reply } = job;
        // With inputs waiting, an answer on one thread: sharing one costs more CPU in all (both
        // cores stream the weights), and the other core is needed by DDS. The answer is the same.
        let scratch = if queue.is_empty() { &mut shared } else { &mut solo };
        let answered = match answer_objects(&model, &settings, &request, &placement, scratch) {
            Ok(a) => a,
            Err(e) => {
                // the settings were checked at start-up or with the request: this is a bug
                error!("no answer for the input at stamp {}: {e}", request.header.stamp);
                if let Reply::Service { id, .. } = reply {
                    let _ = responses
                        .send((id, failure(&request.header, model.model_id(), e.to_string())));
                }
                continue;
            }
        };
        let header = super::msgs::Header {
            stamp: request.header.stamp,
            frame_id: placement.frame_id.clone(),
        };
        let started = Instant::now();
        // the grasps go out first (they are what clients wait for); poses and markers after
        let sent = match reply {
            Reply::Pair => out.hands.publish(pair_answer(&answered)).map_err(|e| format!("{e:?}")),
            Reply::Detections { skipped } => out
                .detection_grasps
                .publish(detection_answer(&model, &answered, &header, skipped))
                .map_err(|e| format!("{e:?}")),
            Reply::Service { id, skipped } => {
                let resp = GenerateGraspsResponse {
                    success: true,
                    message: String::new(),
                    grasps: detection_answer(&model, &answered, &header, skipped),
                };
                let _ = responses.send((id, resp));
                Ok(())
            }
        };
        let publish = started.elapsed();
        let topics = !matches!(reply, Reply::Service { .. });
        let poses_sent = match topics {
            true => out
                .gripper_poses
                .publish(all_gripper_poses(&answered, &header))
                .map_err(|e| format!("{e:?}")),
            false => Ok(()),
        };
        // the throttle counts an admitted answer whether or not anyone reads its markers, so that a
        // visualiser that subscribes later is shown the answers a replay would draw
        let draw = topics
            && throttle.admit(request.header.stamp)
            && out.markers_readers.any(Instant::now(), || discovered_readers(&out.context));
        let markers_sent = match draw {
            true => out
                .markers
                .publish(markers(
                    &answered,
                    out.tcp_offset,
                    matches!(reply, Reply::Detections { .. }),
                ))
                .map_err(|e| format!("{e:?}")),
            false => Ok(()),
        };
        let drawing = started.elapsed() - publish;
        let mut s = lock(&stats);
        s.timings.decode.record(answered.times.decode);
        s.timings.quality.record(answered.times.quality);
        s.timings.gripper.record(answered.times.gripper);
        s.timings.publish.record(publish);
        s.timings.markers.record(drawing);
        s.counters.cone_short += answered.cone_short as u64;
        s.counters.markers_drawn += draw as u64;
        match sent.and(poses_sent).and(markers_sent) {
            Ok(()) => s.counters.published += 1,
            Err(e) => {
                s.counters.publish_errors += 1;
                drop(s);
                if let Some(held) = warnings.allow("publish", Instant::now()) {
                    warn!("{}: cannot publish: {e}{}", out.hands_topic, held_back(held));
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_qos_is_rclpys() {
        let q = topic_qos(&NodeParams::default());
        assert!(matches!(q.reliability, Reliability::Reliable { .. }));
        assert_eq!(q.durability, Durability::Volatile);
        assert_eq!(q.history, History::KeepLast { depth: 10 });
    }
}
