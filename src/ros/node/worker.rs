//! The decode worker: one input at a time from the queue, all its objects as one batch (decode,
//! judge, select), then the answer published on its topic or handed to the loop as a response.

use std::sync::Arc;
use std::time::Instant;

use ros2_client::{Context, Publisher};
use tracing::{error, warn};

use crate::model::kernels::Scratch;
use crate::ros::answer::answer_objects;
use crate::ros::answer::markers::{answer_markers, MarkerThrottle};
use crate::ros::answer::messages::{
    all_gripper_poses, detection_answer, failed_response, pair_answer,
};
use crate::ros::diagnostics::logging::{WarnLimiter, WARN_INTERVAL};
use crate::ros::diagnostics::stats::SharedStats;
use crate::ros::graph::reader_mix::{discovered_readers, TopicReaders};
use crate::ros::input::queue::{Job, JobQueue, Reply, Responses};
use crate::ros::msgs::{
    DetectionGrasps, GenerateGraspsResponse, HandGraspArray, Header, MarkerArray, PoseArray,
};
use crate::sampler::GraspModel;

/// The node's publishers, which the decode worker owns.
pub(super) struct Outputs {
    pub hands: Publisher<HandGraspArray>,
    pub detection_grasps: Publisher<DetectionGrasps>,
    pub gripper_poses: Publisher<PoseArray>,
    pub markers: Publisher<MarkerArray>,
    /// Markers are drawn only while someone reads them (RViz is often closed on a robot).
    pub markers_readers: TopicReaders,
    /// For discovery's list of readers.
    pub context: Context,
    pub hands_topic: String,
}

/// Serves the queue until it is closed and drained, then gives the model back.
pub(super) fn decode_worker(
    model: GraspModel,
    mut shared: Scratch,
    mut throttle: MarkerThrottle,
    queue: Arc<JobQueue>,
    mut out: Outputs,
    responses: Responses,
    stats: SharedStats,
) -> GraspModel {
    let mut warnings = WarnLimiter::new(WARN_INTERVAL);
    let mut solo = Scratch::default();
    while let Some(job) = queue.pop() {
        let Job { request, accepted, placement, settings, reply } = job;
        stats.lock().decoding_since = Some(Instant::now());
        // With inputs waiting, an answer on one thread: sharing one costs more CPU in all (both
        // cores stream the weights), and the other core is needed by DDS. The answer is the same.
        let scratch = if queue.is_empty() { &mut shared } else { &mut solo };
        let answered = match answer_objects(&model, &settings, &request, &placement, scratch) {
            Ok(a) => a,
            Err(e) => {
                // the settings were checked at start-up or with the request: this is a bug
                error!("no answer for the input at stamp {}: {e}", request.header.stamp);
                if let Reply::Service { id, .. } = reply {
                    let _ = responses.send((
                        id,
                        failed_response(&request.header, model.model_id(), e.to_string()),
                    ));
                }
                stats.lock().decoding_since = None;
                continue;
            }
        };
        let header = Header { stamp: request.header.stamp, frame_id: placement.frame_id.clone() };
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
        throttle.set_rate(settings.markers_max_rate);
        let draw = topics
            && throttle.admit(request.header.stamp)
            && out.markers_readers.any(Instant::now(), || discovered_readers(&out.context));
        let markers_sent = match draw {
            true => out
                .markers
                .publish(answer_markers(
                    &answered,
                    settings.gripper.tcp_offset,
                    matches!(reply, Reply::Detections { .. }),
                ))
                .map_err(|e| format!("{e:?}")),
            false => Ok(()),
        };
        let drawing = started.elapsed() - publish;
        let mut s = stats.lock();
        s.decoding_since = None;
        s.latency.record(accepted.elapsed());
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
                    warn!("{}: cannot publish: {e}{held}", out.hands_topic);
                }
            }
        }
    }
    model
}
