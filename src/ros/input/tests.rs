//! The intake's log lines name the node's resolved names, whatever the remapping.

use std::io::Write;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use ros2_client::RmwRequestId;

use super::tf::TfTopic;
use super::{Intake, Undecodable};
use crate::ros::answer::AnswerSettings;
use crate::ros::diagnostics::stats::SharedStats;
use crate::ros::graph::args::parse_ros_args;
use crate::ros::graph::NodeSetup;
use crate::ros::input::queue::JobQueue;
use crate::ros::msgs::GenerateGraspsRequest;
use crate::ros::params::MAX_NUM_SAMPLES;

/// Everything the code under test logs, as text.
#[derive(Clone, Default)]
struct CapturedLog(Arc<Mutex<Vec<u8>>>);

impl Write for CapturedLog {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.lock().unwrap().extend_from_slice(buf);
        Ok(buf.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl CapturedLog {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.0.lock().unwrap()).into_owned()
    }

    /// Runs `f` with this log as the thread's tracing subscriber.
    fn during(&self, f: impl FnOnce()) {
        let log = self.clone();
        let subscriber =
            tracing_subscriber::fmt().with_writer(move || log.clone()).with_ansi(false).finish();
        tracing::subscriber::with_default(subscriber, f);
    }
}

fn setup(ros_args: &[&str]) -> NodeSetup {
    let args: Vec<String> = ros_args.iter().map(|a| a.to_string()).collect();
    NodeSetup::from_args(&parse_ros_args(&args).unwrap(), 0).unwrap()
}

#[test]
fn log_lines_name_the_remapped_service_and_tf_topics() {
    let setup = setup(&[
        "--ros-args",
        "-r",
        "__ns:=/arm",
        "-r",
        "~/generate_grasps:=/planner/grasp_request",
        "-r",
        "/tf_static:=/arm/tf_static",
    ]);
    assert_eq!(setup.service_name, "/planner/grasp_request");
    assert_eq!(setup.tf_static_topic, "/arm/tf_static");
    let (responses, mut answered) = tokio::sync::mpsc::unbounded_channel();
    let mut intake = Intake::new(
        &setup,
        Arc::new(AnswerSettings::new(4, 0)),
        Arc::new(JobQueue::new(4)),
        SharedStats::default(),
        responses,
        "test_model",
    );
    let too_many = GenerateGraspsRequest {
        num_samples: MAX_NUM_SAMPLES as u32 + 1,
        ..GenerateGraspsRequest::default()
    };
    let log = CapturedLog::default();
    log.during(|| {
        let now = Instant::now();
        intake.service(RmwRequestId::default(), too_many, now);
        intake.tf(Err(Undecodable("2 bytes, too short".into())), TfTopic::Static, now);
    });
    let text = log.text();
    assert!(text.contains("/planner/grasp_request: request refused: num_samples"), "{text}");
    assert!(text.contains("/arm/tf_static: undecodable: 2 bytes, too short"), "{text}");
    assert!(!text.contains("generate_grasps") && !text.contains(" /tf_static"), "{text}");
    // the refused request is answered at once, not dropped
    let (_, response) = answered.try_recv().expect("a response to the refused request");
    assert!(!response.success && response.message.contains("num_samples"), "{response:?}");
}

#[test]
fn a_live_change_applies_to_inputs_accepted_after_it_and_queued_ones_keep_theirs() {
    use crate::ros::input::validate::tests::{box_at, pose_at};
    use crate::ros::msgs::Time;
    let setup = setup(&[]);
    let queue = Arc::new(JobQueue::new(4));
    let (responses, _answered) = tokio::sync::mpsc::unbounded_channel();
    let mut intake = Intake::new(
        &setup,
        Arc::new(AnswerSettings::new(4, 0)),
        Arc::clone(&queue),
        SharedStats::default(),
        responses,
        "test_model",
    );
    let now = Instant::now();
    let pair = |intake: &mut Intake, sec: i32| {
        let stamp = Time::new(sec, 0);
        intake.pose(Ok(pose_at([0.0, 0.0, -0.5], [0.0; 3], stamp, "camera")), now);
        intake.object_box(Ok(box_at([0.0, 0.0, -0.5], stamp, "camera")), now);
    };
    pair(&mut intake, 1);
    let mut changed = setup.params.clone();
    changed.num_samples = 2;
    changed.target_frame = "base_link".into();
    intake.reconfigure(&changed, Arc::new(AnswerSettings::new(2, 0)));
    pair(&mut intake, 2);
    // the second pair waits for a transform to base_link that has not come
    assert_eq!(queue.len(), 1);
    assert_eq!(queue.pop().unwrap().settings.num_samples, 4, "a queued input keeps its settings");
    intake.expire(now + std::time::Duration::from_secs(1));
    assert_eq!(intake.stats.lock().counters.invalid_for(super::Reason::NoTransform), 1);
}
