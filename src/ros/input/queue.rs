//! The hand-off from the receive loop to the decode worker: the job (an input, where its answer
//! goes, the settings it is answered with) and the bounded queue between them.

use std::collections::VecDeque;
use std::sync::{Arc, Condvar, Mutex};
use std::time::Instant;

use ros2_client::RmwRequestId;
use tokio::sync::mpsc::UnboundedSender;

use crate::locks::{lock_unpoisoned, wait_unpoisoned};
use crate::ros::answer::{AnswerSettings, Placement, Request};
use crate::ros::msgs::GenerateGraspsResponse;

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
    /// When the intake accepted the input (the start of the latency /diagnostics reports).
    pub accepted: Instant,
    pub placement: Placement,
    pub settings: Arc<AnswerSettings>,
    pub reply: Reply,
}

/// A service response on its way to the node's loop, which owns the server.
pub type Responses = UnboundedSender<(RmwRequestId, GenerateGraspsResponse)>;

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
        let mut s = lock_unpoisoned(&self.state);
        let dropped = if s.0.len() >= self.capacity { s.0.pop_front() } else { None };
        s.0.push_back(job);
        self.ready.notify_one();
        dropped
    }

    /// The next job; `None` once closed (jobs still queued are served first).
    pub fn pop(&self) -> Option<Job> {
        let mut s = lock_unpoisoned(&self.state);
        loop {
            if let Some(j) = s.0.pop_front() {
                return Some(j);
            }
            if s.1 {
                return None;
            }
            s = wait_unpoisoned(&self.ready, s);
        }
    }

    /// Whether no job is waiting.
    pub fn len(&self) -> usize {
        lock_unpoisoned(&self.state).0.len()
    }

    pub fn is_empty(&self) -> bool {
        lock_unpoisoned(&self.state).0.is_empty()
    }

    pub fn close(&self) {
        lock_unpoisoned(&self.state).1 = true;
        self.ready.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job(sec: i32) -> Job {
        use crate::ros::input::validate::build_condition;
        use crate::ros::input::validate::tests::{box_at, pose_at};
        use crate::ros::msgs::Time;
        use crate::ros::params::InputConvention;
        let pose = pose_at([0.0, 0.0, -0.5], [0.0; 3], Time::new(sec, 0), "c");
        let object = box_at([0.0, 0.0, -0.5], Time::new(sec, 0), "c");
        let condition = build_condition(&pose, &object, InputConvention::OpenGl, 0.5).unwrap();
        let settings = Arc::new(AnswerSettings::new(2, 0));
        Job {
            accepted: Instant::now(),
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
