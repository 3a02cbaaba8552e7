//! The running node, in the steps of a managed node's life, which [`run_node`] takes in order:
//! - [`configure`]: the model and the settings every answer starts from, checked against it;
//! - [`Participant::join`]: the node in the ROS graph in every state (DDS context, ROS node,
//!   /rosout, parameter services);
//! - [`Active::start`]: the subscriptions, the publishers, the server and the decode worker;
//!   [`Active::serve_until`] is the receive loop;
//! - [`Active::stop`]: no more inputs; what is queued is answered and the model comes back.
//!
//! The receive loop never blocks on the model: it hands each good input to a worker thread through
//! a bounded queue, so DDS samples are always taken promptly and every drop is one we count. The
//! worker decodes one input at a time, all its objects as one batch.

mod entities;
mod worker;

use std::fmt::Debug;
use std::future::Future;
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use anyhow::{anyhow, Context as _, Result};
use futures::future::FusedFuture;
use futures::{FutureExt, StreamExt};
use ros2_client::{Context, NodeName, NodeOptions, RmwRequestId, RosoutRaw};
use tokio::sync::mpsc::{unbounded_channel, UnboundedReceiver, UnboundedSender};
use tracing::{error, info, warn};

use crate::data::prepared::file_sha256;
use crate::gripper::GripperParams;
use crate::model::kernels::Scratch;
use crate::model_dir::WEIGHTS_FILE;
use crate::quality::ranking::ApproachCone;
use crate::ros::answer::markers::MarkerThrottle;
use crate::ros::answer::AnswerSettings;
use crate::ros::diagnostics::health::{Identity, Reporter, Thresholds};
use crate::ros::diagnostics::logging::{self, RosoutRegistration};
use crate::ros::diagnostics::stats::{Counters, SharedStats};
use crate::ros::graph::context::dds_context;
use crate::ros::graph::qos::service_qos;
use crate::ros::graph::reader_mix::{warn_of_mixed_readers, ReaderMix};
use crate::ros::graph::NodeSetup;
use crate::ros::input::queue::JobQueue;
use crate::ros::input::tf::TfTopic;
use crate::ros::input::{Intake, Undecodable};
use crate::ros::msgs::{DiagnosticArray, GenerateGraspsResponse, Header, Time};
use crate::ros::params::services::{ParameterServices, SetCheck};
use crate::ros::params::{Choice, NodeParams};
use crate::sampler::GraspModel;
use entities::{create_diagnostics, create_outputs, Inputs};

/// How often queued messages are checked against `sync_timeout`.
const EXPIRY_TICK: Duration = Duration::from_millis(20);
/// How often the output topics' discovered readers are looked at (see `reader_mix`).
const READER_CHECK_PERIOD: Duration = Duration::from_secs(1);
/// How often /diagnostics is published (diagnostic_updater's default period).
const DIAGNOSTICS_PERIOD: Duration = Duration::from_secs(1);
/// A decode of one input longer than this is a stuck worker (ERROR on /diagnostics): the
/// largest answers (1,024 grasps of several detections, refined) take well under a second.
const STUCK_AFTER: Duration = Duration::from_secs(5);

/// Loads the model named by the parameters; the error names the file and what was wrong.
pub fn load_model(p: &NodeParams) -> Result<GraspModel> {
    GraspModel::load(&p.model_path).map_err(|e| anyhow!("cannot load the model: {e}"))
}

/// The settings every answer starts from, checked against the model: a bad combination (a
/// positive min_score without a calibration, a bad cone or gripper) stops the start-up.
pub fn answer_settings(p: &NodeParams, model: &GraspModel) -> Result<AnswerSettings> {
    answer_settings_for(p, model.quality_calibration().is_some())
}

/// [`answer_settings`] for a model that has (`calibrated`) or lacks a quality calibration: the
/// check a live parameter change must pass too.
pub fn answer_settings_for(p: &NodeParams, calibrated: bool) -> Result<AnswerSettings> {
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
        markers_max_rate: p.markers_max_rate,
    };
    settings.check_calibrated(calibrated)?;
    Ok(settings)
}

/// What configure gives: the model, and the settings every answer starts from, checked against it.
pub struct Configured {
    pub model: GraspModel,
    pub settings: Arc<AnswerSettings>,
}

/// Checks the parameters against `model`; a bad combination (a positive min_score without a
/// calibration, a bad cone or gripper) is an error.
pub fn configure(setup: &NodeSetup, model: GraspModel) -> Result<Configured> {
    let settings = Arc::new(answer_settings(&setup.params, &model)?);
    Ok(Configured { model, settings })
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

async fn serve(
    setup: &NodeSetup,
    model: GraspModel,
    shutdown: impl Future<Output = ()>,
) -> Result<Counters> {
    let configured = configure(setup, model)?;
    let calibrated = configured.model.quality_calibration().is_some();
    let (changes_tx, mut changes) = unbounded_channel::<NodeParams>();
    let check: SetCheck = Box::new(move |p: &NodeParams| {
        answer_settings_for(p, calibrated).map(|_| ()).map_err(|e| format!("{e:#}"))
    });
    let mut participant = Participant::join(setup, check, changes_tx)?;
    announce(setup, &configured.model);
    let stats = SharedStats::default();
    let mut active = Active::start(&mut participant, setup, configured, stats.clone())?;
    let spin = participant.spinner.spin().fuse();
    let parameter_services = participant.parameters.serve().fuse();
    futures::pin_mut!(spin, parameter_services, shutdown);
    active
        .serve_until(
            &participant.context,
            setup,
            &mut changes,
            &mut spin,
            &mut parameter_services,
            shutdown,
        )
        .await;
    info!("shutting down");
    active.stop()?;
    stats.log_period();
    let counters = stats.lock().counters.clone();
    // the node tells its spinner to stop when dropped, so it goes before the spinner does
    drop(participant.node);
    Ok(counters)
}

/// The node in the ROS graph, in every state of its life: the DDS context, the ROS node, its
/// /rosout writer and its parameter services.
///
/// Fields drop in this order: the /rosout writer's registration and the node go before the DDS
/// context they were made in (a writer removed after it logs an ERROR).
pub struct Participant {
    _rosout: Option<RosoutRegistration>,
    node: ros2_client::Node,
    node_name: NodeName,
    spinner: ros2_client::Spinner,
    parameters: ParameterServices,
    context: Context,
}

impl Participant {
    /// Joins the graph; `ros2 param set` changes that pass `check` are sent on `changes`.
    pub fn join(
        setup: &NodeSetup,
        check: SetCheck,
        changes: UnboundedSender<NodeParams>,
    ) -> Result<Participant> {
        let context = dds_context(setup.domain_id, setup.localhost_only)?;
        let node_name = NodeName::new(&setup.namespace, &setup.node_name)
            .map_err(|e| anyhow!("node name: {e}"))?;
        // the parameter services are ours (`params::services`): they describe each parameter
        let options =
            NodeOptions::new().enable_rosout(setup.rosout).start_parameter_services(false);
        let mut node = context
            .new_node(node_name.clone(), options)
            .map_err(|e| anyhow!("cannot create the node: {e}"))?;
        let rosout = setup.rosout.then(|| {
            let name = logging::logger_name(&setup.node_fqn());
            logging::register_rosout(node.rosout_writer(), name)
        });
        let spinner =
            node.spinner().map_err(|e| anyhow!("cannot start the node's spinner: {e:?}"))?;
        let parameters = ParameterServices::new(
            &mut node,
            &context,
            &setup.node_fqn(),
            &service_qos(),
            setup.params.clone(),
            check,
            changes,
        )?;
        Ok(Participant { _rosout: rosout, node, node_name, spinner, parameters, context })
    }
}

/// A service response on its way from the worker (or the intake) to the loop, which owns the server.
type Response = (RmwRequestId, GenerateGraspsResponse);

/// The node while it answers: its inputs, the receive side, and the worker behind the queue.
pub struct Active {
    inputs: Inputs,
    intake: Intake,
    queue: Arc<JobQueue>,
    worker: JoinHandle<GraspModel>,
    responses: UnboundedReceiver<Response>,
    diagnostics: ros2_client::Publisher<DiagnosticArray>,
    health: Reporter,
    /// The settings new inputs are answered with; given back with the model when the node stops.
    settings: Arc<AnswerSettings>,
    /// Whether the model has a quality calibration (for the checks of live parameter changes).
    calibrated: bool,
    stats: SharedStats,
}

impl Active {
    /// Subscribes, creates the publishers and the server, and starts the decode worker with the
    /// model.
    pub fn start(
        participant: &mut Participant,
        setup: &NodeSetup,
        configured: Configured,
        stats: SharedStats,
    ) -> Result<Active> {
        let p = &setup.params;
        let Configured { model, settings } = configured;
        let calibrated = model.quality_calibration().is_some();
        let inputs = Inputs::create(&mut participant.node, setup)?;
        let diagnostics = create_diagnostics(&mut participant.node, setup)?;
        let health = Reporter::new(identity(setup, &model), thresholds(p), Instant::now());
        let outputs = create_outputs(
            &participant.context,
            &mut participant.node,
            &participant.node_name,
            setup,
        )?;
        let queue = Arc::new(JobQueue::new(p.queue_size));
        let (responses_tx, responses) = unbounded_channel::<Response>();
        let intake = Intake::new(
            setup,
            Arc::clone(&settings),
            Arc::clone(&queue),
            stats.clone(),
            responses_tx.clone(),
            model.model_id(),
        );
        let throttle = MarkerThrottle::new(p.markers_max_rate);
        let scratch = Scratch::with_threads(p.decode_threads);
        let worker_queue = Arc::clone(&queue);
        let worker_stats = stats.clone();
        let worker = std::thread::Builder::new()
            .name("grasp_decoder".into())
            .spawn(move || {
                worker::decode_worker(
                    model,
                    scratch,
                    throttle,
                    worker_queue,
                    outputs,
                    responses_tx,
                    worker_stats,
                )
            })
            .context("cannot start the decoder thread")?;
        Ok(Active {
            inputs,
            intake,
            queue,
            worker,
            responses,
            diagnostics,
            health,
            settings,
            calibrated,
            stats,
        })
    }

    /// The receive loop: takes every input as it arrives, sends the responses the worker made,
    /// and on its tick expires what waited too long and logs the stats, until `shutdown`.
    pub async fn serve_until(
        &mut self,
        context: &Context,
        setup: &NodeSetup,
        changes: &mut UnboundedReceiver<NodeParams>,
        spin: &mut (impl FusedFuture<Output = impl Debug> + Unpin),
        parameter_services: &mut (impl FusedFuture<Output = ()> + Unpin),
        shutdown: impl Future<Output = ()> + Unpin,
    ) {
        let mut p = setup.params.clone();
        let Active {
            inputs,
            intake,
            responses,
            queue,
            diagnostics,
            health,
            settings,
            calibrated,
            stats,
            ..
        } = self;
        let pose_stream = inputs.pose.async_stream();
        let box_stream = inputs.object_box.async_stream();
        let detections_stream = inputs.detections.async_stream();
        let tf_stream = inputs.tf.async_stream();
        let tf_static_stream = inputs.tf_static.async_stream();
        let requests = inputs.server.receive_request_stream();
        futures::pin_mut!(
            pose_stream,
            box_stream,
            detections_stream,
            tf_stream,
            tf_static_stream,
            requests
        );
        let mut shutdown = shutdown;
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
        let mut diagnostics_tick = tokio::time::interval(DIAGNOSTICS_PERIOD);
        diagnostics_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let text = |e: ros2_client::ReadError| Undecodable(format!("{e:?}"));
        loop {
            tokio::select! {
                _ = &mut shutdown => break,
                r = &mut *spin => {
                    // discovery bookkeeping stops; topics keep working
                    error!("the node's spinner stopped: {r:?}");
                }
                _ = &mut *parameter_services => error!("the parameter services stopped; topics keep working"),
                Some(m) = pose_stream.next() => intake.pose(m.map(|(msg, _)| msg).map_err(text), Instant::now()),
                Some(m) = box_stream.next() => intake.object_box(m.map(|(msg, _)| msg).map_err(text), Instant::now()),
                Some(m) = detections_stream.next() => intake.detections(m.map(|(msg, _)| msg).map_err(text), Instant::now()),
                Some(m) = tf_stream.next() => intake.tf(m.map(|(msg, _)| msg).map_err(text), TfTopic::Dynamic, Instant::now()),
                Some(m) = tf_static_stream.next() => intake.tf(m.map(|(msg, _)| msg).map_err(text), TfTopic::Static, Instant::now()),
                Some(r) = requests.next() => match r {
                    Ok((id, req)) => intake.service(id, req, Instant::now()),
                    Err(e) => warn!("{}: cannot read a request: {e:?}", setup.service_name),
                },
                Some(changed) = changes.recv() => {
                    // checked by the parameter services: an error here would be a bug, kept visible
                    match answer_settings_for(&changed, *calibrated) {
                        Ok(s) => {
                            *settings = Arc::new(s);
                            intake.reconfigure(&changed, Arc::clone(settings));
                            health.set_thresholds(thresholds(&changed));
                            logging::init(changed.log_level);
                            p = changed;
                        }
                        Err(e) => error!("a parameter change that passed its checks cannot be applied: {e:#}"),
                    }
                }
                Some((id, resp)) = responses.recv() => {
                    if let Err(e) = inputs.server.send_response(id, resp) {
                        warn!("{}: cannot send a response: {e:?}", setup.service_name);
                    }
                }
                _ = diagnostics_tick.tick() => {
                    let status = health.report(&mut stats.lock(), queue.len(), "active", Instant::now());
                    let array = DiagnosticArray { header: Header { stamp: wall_clock(), frame_id: String::new() }, status: vec![status] };
                    if let Err(e) = diagnostics.publish(array) {
                        warn!("{}: cannot publish: {e:?}", setup.diagnostics_topic);
                    }
                }
                _ = tick.tick() => {
                    let now = Instant::now();
                    intake.expire(now);
                    if now.duration_since(last_reader_check) >= READER_CHECK_PERIOD {
                        last_reader_check = now;
                        warn_of_mixed_readers(context, &mut reader_mix, p.output_max_samples);
                    }
                    if p.stats_period > 0.0 && now.duration_since(last_stats).as_secs_f64() >= p.stats_period {
                        last_stats = now;
                        stats.log_period();
                    }
                }
            }
        }
    }

    /// Takes no more inputs, answers every queued one (responses included), and gives the model
    /// and its settings back.
    pub fn stop(self) -> Result<Configured> {
        let Active { inputs, intake, queue, worker, mut responses, settings, .. } = self;
        queue.close();
        let model = worker.join().map_err(|_| anyhow!("the decoder thread panicked"))?;
        while let Ok((id, resp)) = responses.try_recv() {
            let _ = inputs.server.send_response(id, resp);
        }
        drop(intake);
        Ok(Configured { model, settings })
    }
}

/// What /diagnostics says of the node in every report.
fn identity(setup: &NodeSetup, model: &GraspModel) -> Identity {
    let p = &setup.params;
    let weights = p.model_path.join(WEIGHTS_FILE);
    Identity {
        node: setup.node_fqn(),
        hardware_id: std::fs::read_to_string("/proc/sys/kernel/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_default(),
        kernel: model.kernel_name().to_string(),
        decode_threads: p.decode_threads,
        model_path: p.model_path.display().to_string(),
        model_sha256: file_sha256(&weights)
            .unwrap_or_else(|e| format!("unknown ({}: {e})", weights.display())),
        model_id: model.model_id().to_string(),
        output_max_samples: p.output_max_samples,
    }
}

fn thresholds(p: &NodeParams) -> Thresholds {
    Thresholds {
        max_latency: Duration::from_secs_f64(p.diagnostics_max_latency),
        stuck_after: STUCK_AFTER,
    }
}

/// The wall clock as a ROS stamp (the node keeps no ROS clock: its answers carry input stamps).
fn wall_clock() -> Time {
    let since_epoch =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    Time::new(since_epoch.as_secs() as i32, since_epoch.subsec_nanos())
}

/// The start-up lines: the model and how it serves, the names, the ranking and the output frame.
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
