//! The node's receive side: per-message checks, pairing, detection arrays, service requests, the
//! wait for a transform to `target_frame`, and the hand-off to the decoder through a bounded queue.
//!
//! Nothing here blocks: an input whose transform has not arrived yet waits in a pending queue,
//! retried whenever TF messages arrive and on the node's tick, until `transform_timeout` passes.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use ros2_client::RmwRequestId;
use tokio::sync::mpsc::UnboundedSender;
use tracing::warn;

use super::answer::{AnswerSettings, Placement, Request};
use super::detections::{detection_requests, DetectionBatch};
use super::logging::WarnLimiter;
use super::msgs::{
    Detection3DArray, DetectionGrasps, GenerateGraspsRequest, GenerateGraspsResponse, Header,
    ObjectBox, PoseStamped, TFMessage, Time,
};
use super::node::{lock, NodeSetup, SharedStats, WARN_INTERVAL};
use super::params::{InputConvention, MAX_NUM_SAMPLES};
use super::stats::Source;
use super::sync::{DropReason, Dropped, Pairer, TimeJump, Timeline};
use super::tf::{LookupError, TfBuffer, TfTopic};
use super::validate::{build_condition, check_box, check_pose, Invalid, Reason};
use crate::quality::ranking::ApproachCone;
use crate::quality::QualityError;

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

/// Where a job's answer goes.
#[derive(Debug, Clone)]
pub enum Reply {
    /// grasp/hands (a pose + box pair).
    Pair,
    /// grasp/detection_grasps.
    Detections { skipped: u32 },
    /// The response to a generate_grasps request.
    Service { id: RmwRequestId, skipped: u32 },
}

/// One input waiting for the decoder, with where and how to answer it.
pub struct Job {
    pub request: Request,
    pub placement: Placement,
    pub settings: Arc<AnswerSettings>,
    pub reply: Reply,
}

/// A service response on its way to the node's loop, which owns the server.
pub type Responses = UnboundedSender<(RmwRequestId, GenerateGraspsResponse)>;

/// A refused or unanswerable service request's response.
pub fn failure(header: &Header, model_id: &str, message: String) -> GenerateGraspsResponse {
    GenerateGraspsResponse {
        success: false,
        message,
        grasps: DetectionGrasps {
            header: header.clone(),
            model_id: model_id.to_string(),
            ..Default::default()
        },
    }
}

/// An input waiting for its transform.
struct Waiting {
    job: Job,
    target: String,
    deadline: Instant,
}

pub(crate) struct Intake {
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
    pub(crate) fn new(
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

    fn source_name(&self, s: Source) -> String {
        match s {
            Source::Pose => self.pose_topic.clone(),
            Source::Box => self.box_topic.clone(),
            Source::Pair => format!("{} + {}", self.pose_topic, self.box_topic),
            Source::Detections => self.detections_topic.clone(),
            Source::Service => "generate_grasps".into(),
            Source::Tf => "/tf".into(),
        }
    }

    fn reject(&mut self, source: Source, inv: &Invalid, now: Instant) {
        lock(&self.stats).counters.count_invalid(source, inv.reason);
        let topic = self.source_name(source);
        if let Some(held) = self.warnings.allow(&format!("{topic}/{}", inv.reason.name()), now) {
            warn!(
                "{topic}: {}: {}; no answer for it{}",
                inv.reason.name(),
                inv.detail,
                held_back(held)
            );
        }
    }

    /// The message, or `None` when it could not be decoded (rejected and counted).
    fn decoded<T>(
        &mut self,
        msg: Result<T, Undecodable>,
        source: Source,
        now: Instant,
    ) -> Option<T> {
        msg.map_err(|e| {
            self.reject(source, &Invalid { reason: Reason::Undecodable, detail: e.0 }, now)
        })
        .ok()
    }

    pub fn pose(&mut self, msg: Result<PoseStamped, Undecodable>, now: Instant) {
        lock(&self.stats).counters.received_pose += 1;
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

    pub fn boxed(&mut self, msg: Result<ObjectBox, Undecodable>, now: Instant) {
        lock(&self.stats).counters.received_box += 1;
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
        lock(&self.stats).counters.received_detections += 1;
        let Some(msg) = self.decoded(msg, Source::Detections, now) else { return };
        let batch = match self.checked_detections(&msg, Source::Detections, now) {
            Ok(b) => b,
            Err(inv) => return self.reject(Source::Detections, &inv, now),
        };
        self.observe_time(Source::Detections, msg.header.stamp);
        let reply = Reply::Detections { skipped: batch.skipped.len() as u32 };
        let job = Job {
            request: Request::detections(msg.header, &batch),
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
        lock(&self.stats).counters.service_requests += 1;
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
            request: Request::detections(header, &batch),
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
        lock(&self.stats).counters.service_failures += 1;
        if let Some(held) = self.warnings.allow("generate_grasps/refused", Instant::now()) {
            warn!("generate_grasps: request refused: {message}{}", held_back(held));
        }
        // the loop is gone only at shutdown, when no answer can go out anyway
        let _ = self.responses.send((id, failure(header, &self.model_id, message)));
    }

    /// A TFMessage of `/tf` or `/tf_static`: into the buffer, then the waiting inputs are tried again.
    pub fn tf(&mut self, msg: Result<TFMessage, Undecodable>, topic: TfTopic, now: Instant) {
        let Some(msg) = self.decoded(msg, Source::Tf, now) else { return };
        for e in self.tf.insert(&msg, topic) {
            if let Some(held) = self.warnings.allow("tf/refused", now) {
                warn!(
                    "{}: {e}; the transform is ignored{}",
                    if topic == TfTopic::Static { "/tf_static" } else { "/tf" },
                    held_back(held)
                );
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
        lock(&self.stats).counters.normalised_quaternions += 1;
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
        let mut s = lock(&self.stats);
        s.counters.time_jumps += 1;
        cleared.iter().for_each(|d| s.counters.count_dropped(d.reason));
        drop(s);
        warn!("time jumped back from {from} to {to} (a looped or replayed bag, or a restarted clock): dropped {} unpaired messages of the old timeline and cleared the /tf history", cleared.len());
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
        lock(&self.stats).counters.count_dropped(reason);
        if let Some(held) = self.warnings.allow(&format!("{topic}/{}", reason.name()), now) {
            warn!("{topic}: dropped {what}: {}{}", reason.name(), held_back(held));
        }
    }

    fn pair(&mut self, pose: PoseStamped, boxed: ObjectBox, now: Instant) {
        lock(&self.stats).counters.paired += 1;
        match build_condition(&pose, &boxed, self.convention, self.max_box_offset) {
            Err(inv) => self.reject(Source::Pair, &inv, now),
            Ok(condition) => {
                let job = Job {
                    request: Request::pair(pose.header, &boxed, condition),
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

pub fn held_back(n: u64) -> String {
    if n == 0 {
        String::new()
    } else {
        format!(" ({n} more like it held back)")
    }
}

/// A bounded queue that makes room by dropping its oldest job, so the freshest input is served.
pub struct JobQueue {
    state: Mutex<(VecDeque<Job>, bool)>,
    ready: Condvar,
    capacity: usize,
}

impl JobQueue {
    pub fn new(capacity: usize) -> Self {
        Self {
            state: Mutex::new((VecDeque::with_capacity(capacity), false)),
            ready: Condvar::new(),
            capacity,
        }
    }

    /// Queues a job; returns the one dropped to make room, if any.
    pub fn push(&self, job: Job) -> Option<Job> {
        let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        let dropped = if s.0.len() >= self.capacity { s.0.pop_front() } else { None };
        s.0.push_back(job);
        self.ready.notify_one();
        dropped
    }

    /// The next job; `None` once closed (jobs still queued are served first).
    pub fn pop(&self) -> Option<Job> {
        let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if let Some(j) = s.0.pop_front() {
                return Some(j);
            }
            if s.1 {
                return None;
            }
            s = self.ready.wait(s).unwrap_or_else(|e| e.into_inner());
        }
    }

    /// Whether no job is waiting.
    pub fn is_empty(&self) -> bool {
        self.state.lock().unwrap_or_else(|e| e.into_inner()).0.is_empty()
    }

    pub fn close(&self) {
        self.state.lock().unwrap_or_else(|e| e.into_inner()).1 = true;
        self.ready.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job(sec: i32) -> Job {
        use crate::ros::validate::tests::{box_at, pose_at};
        let pose = pose_at([0.0, 0.0, -0.5], [0.0; 3], Time::new(sec, 0), "c");
        let object = box_at([0.0, 0.0, -0.5], Time::new(sec, 0), "c");
        let condition = build_condition(&pose, &object, InputConvention::OpenGl, 0.5).unwrap();
        let settings = Arc::new(AnswerSettings::new(2, 0));
        Job {
            request: Request::pair(pose.header, &object, condition),
            placement: Placement::default(),
            settings,
            reply: Reply::Pair,
        }
    }

    #[test]
    fn the_job_queue_drops_its_oldest_and_drains_after_close() {
        let q = JobQueue::new(2);
        assert!(q.push(job(1)).is_none());
        assert!(q.push(job(2)).is_none());
        assert_eq!(q.push(job(3)).map(|j| j.request.header.stamp.sec), Some(1));
        q.close();
        assert_eq!(q.pop().map(|j| j.request.header.stamp.sec), Some(2));
        assert_eq!(q.pop().map(|j| j.request.header.stamp.sec), Some(3));
        assert!(q.pop().is_none());
    }
}
