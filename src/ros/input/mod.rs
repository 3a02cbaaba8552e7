//! The node's receive side: per-message checks, pairing, detection arrays, service requests, the
//! wait for a transform to `target_frame`, and the hand-off to the decoder through a bounded queue.
//!
//! Nothing here blocks: an input whose transform has not arrived yet waits in a pending queue,
//! retried whenever TF messages arrive and on the node's tick, until `transform_timeout` passes.

pub mod detections;
pub mod queue;
pub mod sync;
pub mod tf;
pub mod validate;

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::{Duration, Instant};

use ros2_client::RmwRequestId;
use tracing::warn;

use crate::quality::ranking::ApproachCone;
use crate::quality::QualityError;
use crate::ros::answer::messages::failed_response;
use crate::ros::answer::{AnswerSettings, Placement, Request};
use crate::ros::diagnostics::logging::{WarnLimiter, WARN_INTERVAL};
use crate::ros::diagnostics::reasons::{DropReason, Reason, Source};
use crate::ros::diagnostics::stats::SharedStats;
use crate::ros::graph::NodeSetup;
use crate::ros::msgs::{
    Detection3DArray, GenerateGraspsRequest, Header, ObjectBox, PoseStamped, TFMessage, Time,
};
use crate::ros::params::{InputConvention, NodeParams, MAX_NUM_SAMPLES};
use detections::{detection_requests, DetectionBatch};
use queue::{Job, JobQueue, Reply, Responses};
use sync::{Dropped, Pairer, TimeJump, Timeline};
use tf::{LookupError, TfBuffer, TfTopic};
use validate::{build_condition, check_box, check_pose, Invalid};

/// A sample a subscription could not decode, in the reader's words.
#[derive(Debug, Clone)]
pub struct Undecodable(pub String);

/// Why a GenerateGrasps request is refused before its detections are looked at.
#[derive(Debug, thiserror::Error)]
pub enum RequestError {
    #[error("num_samples is {0}: at most {MAX_NUM_SAMPLES} (0: the node's num_samples)")]
    TooManySamples(i64),
    #[error(transparent)]
    Approach(#[from] QualityError),
}

/// An input waiting for its transform.
struct Waiting {
    job: Job,
    target: String,
    deadline: Instant,
}

/// The receive side's state: the pairer, the TF buffer, the inputs waiting for a transform, and
/// the counters and warnings of what it refuses or drops.
pub struct Intake {
    pairer: Pairer<PoseStamped, ObjectBox>,
    timeline: Timeline<Source>,
    queue: Arc<JobQueue>,
    stats: SharedStats,
    warnings: WarnLimiter,
    warned_normalised: bool,
    convention: InputConvention,
    max_box_offset: f64,
    max_object_size: f64,
    pose_topic: String,
    box_topic: String,
    detections_topic: String,
    service_name: String,
    tf_topic: String,
    tf_static_topic: String,
    settings: Arc<AnswerSettings>,
    target_frame: String,
    tf: TfBuffer,
    waiting: VecDeque<Waiting>,
    transform_timeout: Duration,
    capacity: usize,
    responses: Responses,
    model_id: String,
}

impl Intake {
    pub fn new(
        setup: &NodeSetup,
        settings: Arc<AnswerSettings>,
        queue: Arc<JobQueue>,
        stats: SharedStats,
        responses: Responses,
        model_id: &str,
    ) -> Self {
        let p = &setup.params;
        Self {
            pairer: Pairer::new(p.sync_slop, Duration::from_secs_f64(p.sync_timeout), p.queue_size),
            timeline: Timeline::new(Duration::from_secs_f64(p.time_jump_threshold)),
            queue,
            stats,
            warnings: WarnLimiter::new(WARN_INTERVAL),
            warned_normalised: false,
            convention: p.input_convention,
            max_box_offset: p.max_box_offset,
            max_object_size: p.max_object_size,
            pose_topic: setup.pose_topic.clone(),
            box_topic: setup.box_topic.clone(),
            detections_topic: setup.detections_topic.clone(),
            service_name: setup.service_name.clone(),
            tf_topic: setup.tf_topic.clone(),
            tf_static_topic: setup.tf_static_topic.clone(),
            settings,
            target_frame: p.target_frame.clone(),
            tf: TfBuffer::new(Duration::from_secs_f64(p.tf_buffer_duration)),
            waiting: VecDeque::new(),
            transform_timeout: Duration::from_secs_f64(p.transform_timeout),
            capacity: p.queue_size,
            responses,
            model_id: model_id.to_string(),
        }
    }

    /// Follows a change of the live parameters: inputs accepted from now on are answered with
    /// `settings`; those already queued keep the settings they were accepted with.
    pub fn reconfigure(&mut self, p: &NodeParams, settings: Arc<AnswerSettings>) {
        self.pairer.set_window(p.sync_slop, Duration::from_secs_f64(p.sync_timeout));
        self.timeline.set_threshold(Duration::from_secs_f64(p.time_jump_threshold));
        self.max_box_offset = p.max_box_offset;
        self.max_object_size = p.max_object_size;
        self.target_frame = p.target_frame.clone();
        self.transform_timeout = Duration::from_secs_f64(p.transform_timeout);
        self.settings = settings;
    }

    fn source_name(&self, s: Source) -> String {
        match s {
            Source::Pose => self.pose_topic.clone(),
            Source::Box => self.box_topic.clone(),
            Source::Pair => format!("{} + {}", self.pose_topic, self.box_topic),
            Source::Detections => self.detections_topic.clone(),
            Source::Service => self.service_name.clone(),
            // a TF message names its own topic (see `tf`); this is the dynamic one's
            Source::Tf => self.tf_topic.clone(),
        }
    }

    fn reject(&mut self, source: Source, inv: &Invalid, now: Instant) {
        let topic = self.source_name(source);
        self.reject_from(source, &topic, inv, now);
    }

    /// [`reject`](Self::reject) of an input from `topic`, counted under `source`.
    fn reject_from(&mut self, source: Source, topic: &str, inv: &Invalid, now: Instant) {
        self.stats.lock().counters.count_invalid(source, inv.reason);
        let reason = inv.reason.name();
        if let Some(held) = self.warnings.allow(&format!("{topic}/{reason}"), now) {
            warn!("{topic}: {reason}: {}; no answer for it{held}", inv.detail);
        }
    }

    /// The message, or `None` when it could not be decoded (rejected and counted).
    fn decoded<T>(
        &mut self,
        msg: Result<T, Undecodable>,
        source: Source,
        now: Instant,
    ) -> Option<T> {
        let topic = self.source_name(source);
        self.decoded_from(msg, source, &topic, now)
    }

    /// [`decoded`](Self::decoded) of a message from `topic`, counted under `source`.
    fn decoded_from<T>(
        &mut self,
        msg: Result<T, Undecodable>,
        source: Source,
        topic: &str,
        now: Instant,
    ) -> Option<T> {
        msg.map_err(|e| {
            let inv = Invalid { reason: Reason::Undecodable, detail: e.0 };
            self.reject_from(source, topic, &inv, now)
        })
        .ok()
    }

    pub fn pose(&mut self, msg: Result<PoseStamped, Undecodable>, now: Instant) {
        self.stats.lock().counters.received_pose += 1;
        let Some(msg) = self.decoded(msg, Source::Pose, now) else { return };
        match check_pose(&msg) {
            Err(inv) => return self.reject(Source::Pose, &inv, now),
            Ok(check) if check.normalised => self.normalised(&self.pose_topic.clone()),
            Ok(_) => {}
        }
        self.observe_time(Source::Pose, msg.header.stamp);
        let mut dropped = Vec::new();
        let pair = self.pairer.push_pose(msg.header.stamp, msg, now, &mut dropped);
        self.pushed(pair, dropped, now);
    }

    pub fn object_box(&mut self, msg: Result<ObjectBox, Undecodable>, now: Instant) {
        self.stats.lock().counters.received_box += 1;
        let Some(msg) = self.decoded(msg, Source::Box, now) else { return };
        if let Err(inv) = check_box(&msg) {
            return self.reject(Source::Box, &inv, now);
        }
        self.observe_time(Source::Box, msg.header.stamp);
        let mut dropped = Vec::new();
        let pair = self.pairer.push_box(msg.header.stamp, msg, now, &mut dropped);
        self.pushed(pair, dropped, now);
    }

    /// A detection array: its good detections are one job; each bad one is skipped and counted.
    pub fn detections(&mut self, msg: Result<Detection3DArray, Undecodable>, now: Instant) {
        self.stats.lock().counters.received_detections += 1;
        let Some(msg) = self.decoded(msg, Source::Detections, now) else { return };
        let batch = match self.checked_detections(&msg, Source::Detections, now) {
            Ok(b) => b,
            Err(inv) => return self.reject(Source::Detections, &inv, now),
        };
        self.observe_time(Source::Detections, msg.header.stamp);
        let reply = Reply::Detections { skipped: batch.skipped.len() as u32 };
        let job = Job {
            request: batch.request(msg.header),
            accepted: now,
            placement: Placement::default(),
            settings: Arc::clone(&self.settings),
            reply,
        };
        let target = self.target_frame.clone();
        self.submit(job, target, now);
    }

    /// Splits an array into good objects and skipped ones, counting and warning each skipped one.
    fn checked_detections(
        &mut self,
        msg: &Detection3DArray,
        source: Source,
        now: Instant,
    ) -> Result<DetectionBatch, Invalid> {
        let batch = detection_requests(msg, self.convention, self.max_object_size)?;
        for s in &batch.skipped {
            let inv = Invalid {
                reason: s.invalid.reason,
                detail: format!(
                    "detection {} (id {:?}): {}",
                    s.index, s.detection_id, s.invalid.detail
                ),
            };
            self.reject(source, &inv, now);
        }
        if batch.objects.iter().any(|o| o.normalised) {
            self.normalised(&self.source_name(source));
        }
        Ok(batch)
    }

    /// A generate_grasps request: checked here (a bad one is answered at once), then a job like a
    /// detection array's, with the request's overrides of the parameters.
    pub fn service(&mut self, id: RmwRequestId, req: GenerateGraspsRequest, now: Instant) {
        self.stats.lock().counters.service_requests += 1;
        let header = req.detections.header.clone();
        let settings = match self.service_settings(&req) {
            Ok(s) => s,
            Err(e) => return self.fail(id, &header, e.to_string()),
        };
        let batch = match self.checked_detections(&req.detections, Source::Service, now) {
            Ok(b) => b,
            Err(inv) => {
                return self.fail(
                    id,
                    &header,
                    format!("detections: {}: {}", inv.reason.name(), inv.detail),
                )
            }
        };
        let reply = Reply::Service { id, skipped: batch.skipped.len() as u32 };
        let job = Job {
            request: batch.request(header),
            accepted: now,
            placement: Placement::default(),
            settings: Arc::new(settings),
            reply,
        };
        let target =
            if req.target_frame.is_empty() { self.target_frame.clone() } else { req.target_frame };
        self.submit(job, target, now);
    }

    fn service_settings(
        &self,
        req: &GenerateGraspsRequest,
    ) -> Result<AnswerSettings, RequestError> {
        let mut s = (*self.settings).clone();
        match req.num_samples as i64 {
            0 => {}
            n if n > MAX_NUM_SAMPLES => return Err(RequestError::TooManySamples(n)),
            n => s.num_samples = n as usize,
        }
        if req.use_seed {
            s.seed = req.seed;
        }
        let d = req.approach_direction;
        if [d.x, d.y, d.z] != [0.0; 3] {
            let angle = if req.approach_max_angle == 0.0 {
                s.cone.map_or(60.0, |c| c.max_angle_deg)
            } else {
                req.approach_max_angle
            };
            s.cone = ApproachCone::new([d.x, d.y, d.z], angle)?;
        } else if req.approach_max_angle != 0.0 {
            if let Some(c) = s.cone {
                s.cone =
                    ApproachCone::new(c.direction.into_inner().into(), req.approach_max_angle)?;
            }
        }
        Ok(s)
    }

    fn fail(&mut self, id: RmwRequestId, header: &Header, message: String) {
        self.stats.lock().counters.service_failures += 1;
        if let Some(held) = self.warnings.allow("service/refused", Instant::now()) {
            warn!("{}: request refused: {message}{held}", self.service_name);
        }
        // the loop is gone only at shutdown, when no answer can go out anyway
        let _ = self.responses.send((id, failed_response(header, &self.model_id, message)));
    }

    /// A TFMessage of `/tf` or `/tf_static`: into the buffer, then the waiting inputs are tried again.
    pub fn tf(&mut self, msg: Result<TFMessage, Undecodable>, topic: TfTopic, now: Instant) {
        let name = match topic {
            TfTopic::Static => self.tf_static_topic.clone(),
            TfTopic::Dynamic => self.tf_topic.clone(),
        };
        let Some(msg) = self.decoded_from(msg, Source::Tf, &name, now) else { return };
        for e in self.tf.insert(&msg, topic) {
            if let Some(held) = self.warnings.allow("tf/refused", now) {
                warn!("{name}: {e}; the transform is ignored{held}");
            }
        }
        self.retry_waiting(now);
    }

    /// Places the job in its output frame and queues it, or lets it wait for its transform.
    fn submit(&mut self, mut job: Job, target: String, now: Instant) {
        if target.is_empty() || same_frame(&target, &job.request.header.frame_id) {
            job.placement = Placement {
                frame_id: if target.is_empty() {
                    job.request.header.frame_id.clone()
                } else {
                    target
                },
                output_from_input: None,
            };
            return self.enqueue(job, now);
        }
        let waiting = Waiting { job, target, deadline: now + self.transform_timeout };
        if let Some(w) = self.try_place(waiting, now) {
            if self.waiting.len() >= self.capacity {
                if let Some(old) = self.waiting.pop_front() {
                    self.dropped_job(old.job, DropReason::QueueFull, now);
                }
            }
            self.waiting.push_back(w);
        }
    }

    /// Queues the job if its transform is known (`None`), or gives it back to wait; a transform
    /// that can no longer come, or that did not come in time, ends it as no_transform.
    fn try_place(&mut self, mut w: Waiting, now: Instant) -> Option<Waiting> {
        let header = &w.job.request.header;
        match self.tf.lookup(&w.target, &header.frame_id, header.stamp) {
            Ok(t) => {
                w.job.placement = Placement { frame_id: w.target, output_from_input: Some(t) };
                self.enqueue(w.job, now);
                None
            }
            Err(e) if e.may_succeed_later() && now < w.deadline => Some(w),
            Err(e) => {
                self.no_transform(w.job, &e, now);
                None
            }
        }
    }

    /// Tries every waiting input again (after TF arrived, and on the node's tick), oldest first.
    pub fn retry_waiting(&mut self, now: Instant) {
        for w in std::mem::take(&mut self.waiting) {
            if let Some(w) = self.try_place(w, now) {
                self.waiting.push_back(w);
            }
        }
    }

    fn no_transform(&mut self, job: Job, e: &LookupError, now: Instant) {
        let source = source_of(&job.reply);
        let inv = Invalid {
            reason: Reason::NoTransform,
            detail: format!("stamp {}: {e}", job.request.header.stamp),
        };
        self.reject(source, &inv, now);
        if let Reply::Service { id, .. } = job.reply {
            self.fail(id, &job.request.header, e.to_string());
        }
    }

    fn enqueue(&mut self, job: Job, now: Instant) {
        if let Some(old) = self.queue.push(job) {
            self.dropped_job(old, DropReason::DecodeBacklog, now);
        }
    }

    fn dropped_job(&mut self, job: Job, reason: DropReason, now: Instant) {
        let what = format!("input at stamp {}", job.request.header.stamp);
        let name = self.source_name(source_of(&job.reply));
        self.dropped(&name, reason, &what, now);
        if let Reply::Service { id, .. } = job.reply {
            self.fail(
                id,
                &job.request.header,
                format!("dropped: {} (the node is busy)", reason.name()),
            );
        }
    }

    fn normalised(&mut self, topic: &str) {
        self.stats.lock().counters.normalised_quaternions += 1;
        if !self.warned_normalised {
            self.warned_normalised = true;
            warn!("{topic}: orientation is not a unit quaternion; normalising it (warned once)");
        }
    }

    pub fn expire(&mut self, now: Instant) {
        let mut dropped = Vec::new();
        self.pairer.expire(now, &mut dropped);
        self.sync_dropped(dropped, now);
        self.retry_waiting(now);
    }

    /// A jump back in time (a looped bag, a replay, a restarted simulation) drops the waiting
    /// messages of the old timeline and clears the dynamic transforms (as tf2_ros does when time
    /// goes back).
    fn observe_time(&mut self, topic: Source, stamp: Time) {
        let Some(jump) = self.timeline.observe(topic, stamp) else { return };
        let TimeJump { from, to } = jump;
        let mut cleared = Vec::new();
        self.pairer.drop_old_timeline(self.timeline.new_timeline_ends(jump), &mut cleared);
        self.tf.clear_dynamic();
        let mut s = self.stats.lock();
        s.counters.time_jumps += 1;
        cleared.iter().for_each(|d| s.counters.count_dropped(d.reason));
        drop(s);
        warn!("time jumped back from {from} to {to} (a looped or replayed bag, or a restarted clock): dropped {} unpaired messages of the old timeline and cleared the {} history", cleared.len(), self.tf_topic);
    }

    /// After a pose or box went to the pairer: what it dropped, and the pair it completed.
    fn pushed(
        &mut self,
        pair: Option<(PoseStamped, ObjectBox)>,
        dropped: Vec<Dropped>,
        now: Instant,
    ) {
        self.sync_dropped(dropped, now);
        if let Some((pose, boxed)) = pair {
            self.pair(pose, boxed, now);
        }
    }

    fn sync_dropped(&mut self, dropped: Vec<Dropped>, now: Instant) {
        for Dropped { topic, stamp, reason } in dropped {
            let name = self.source_name(topic.into());
            self.dropped(&name, reason, &format!("stamp {stamp}"), now);
        }
    }

    fn dropped(&mut self, topic: &str, reason: DropReason, what: &str, now: Instant) {
        self.stats.lock().counters.count_dropped(reason);
        if let Some(held) = self.warnings.allow(&format!("{topic}/{}", reason.name()), now) {
            warn!("{topic}: dropped {what}: {}{}", reason.name(), held);
        }
    }

    fn pair(&mut self, pose: PoseStamped, boxed: ObjectBox, now: Instant) {
        self.stats.lock().counters.paired += 1;
        match build_condition(&pose, &boxed, self.convention, self.max_box_offset) {
            Err(inv) => self.reject(Source::Pair, &inv, now),
            Ok(condition) => {
                let job = Job {
                    request: Request::pair(pose.header, &boxed, condition),
                    accepted: now,
                    placement: Placement::default(),
                    settings: Arc::clone(&self.settings),
                    reply: Reply::Pair,
                };
                let target = self.target_frame.clone();
                self.submit(job, target, now);
            }
        }
    }
}

fn source_of(reply: &Reply) -> Source {
    match reply {
        Reply::Pair => Source::Pair,
        Reply::Detections { .. } => Source::Detections,
        Reply::Service { .. } => Source::Service,
    }
}

/// tf2's frame ids: a leading slash is ignored.
fn same_frame(a: &str, b: &str) -> bool {
    a.trim_start_matches('/') == b.trim_start_matches('/')
}

#[cfg(test)]
mod tests;
