//! The node measured end to end over DDS on loopback: the node as a child process of this binary,
//! a client in this process (`ros::client::NodeClient`), one pair at a time for latency, paced
//! pairs for the rate, and the child's resident memory sampled while it serves.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use futures::StreamExt;

use crate::locks::lock_unpoisoned;
use crate::ros::client::{
    example_pair, reliable, ClientError, ClientTopics, Drain, NodeClient, OutputWatcher,
    PROBE_LIMIT,
};
use crate::ros::diagnostics::stats::percentile;
use crate::ros::msgs::{
    type_names, Detection3D, Detection3DArray, DetectionGrasps, Header, ObjectBox, Point,
    PoseStamped, Time, Vector3,
};

/// What can stop a measurement.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    #[error(transparent)]
    Client(#[from] ClientError),
    #[error("{what}: {source}")]
    Io { what: String, source: std::io::Error },
    #[error("the node exited with {0}")]
    NodeFailed(std::process::ExitStatus),
    #[error("no answer within {timeout:?} for stamp {stamp}")]
    Timeout { stamp: Time, timeout: Duration },
    #[error("a sender thread panicked")]
    SenderPanicked,
    #[error("cannot write the synthetic model: {0}")]
    Model(#[from] crate::model_dir::ModelError),
}

fn io(what: &str) -> impl FnOnce(std::io::Error) -> BenchError + '_ {
    move |source| BenchError::Io { what: what.to_string(), source }
}

/// How the benchmark client reads the node's outputs (grasp/hands and grasp/markers).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum OutputReaders {
    /// One reliable reader of each, as rclpy's default profile makes it (a planner).
    Reliable,
    /// One best-effort reader of each.
    BestEffort,
    /// A reliable reader (measured) and, beside it, a best-effort reader of each (a monitoring
    /// tool, `ros2 topic echo --qos-reliability best_effort`).
    Mixed,
}

/// The node as a child process of this binary, on its own domain, loopback only.
pub struct NodeProcess {
    child: Child,
}

impl NodeProcess {
    /// `stats_period` > 0 lets the node print its stats lines (decode and publish times).
    pub fn start(
        model: &Path,
        domain: u16,
        num_samples: usize,
        stats_period: f64,
        extra: &[String],
    ) -> Result<NodeProcess, BenchError> {
        let level = if stats_period > 0.0 { "info" } else { "warn" };
        let exe = std::env::current_exe().map_err(io("cannot find this binary"))?;
        let child = Command::new(exe)
            .args(["node", "--ros-args", "-p"])
            .arg(format!("model_path:={}", model.display()))
            .args([
                "-p",
                &format!("num_samples:={num_samples}"),
                "-p",
                &format!("stats_period:={stats_period}"),
                "-p",
                &format!("log_level:={level}"),
            ])
            .args(extra.iter().flat_map(|p| ["-p", p.as_str()]))
            .env("ROS_DOMAIN_ID", domain.to_string())
            .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
            .stdin(Stdio::null())
            .spawn()
            .map_err(io("cannot start the node"))?;
        Ok(NodeProcess { child })
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// SIGTERM, then waits for a clean exit.
    pub fn stop(mut self) -> Result<(), BenchError> {
        Command::new("kill")
            .arg("-TERM")
            .arg(self.child.id().to_string())
            .status()
            .map_err(io("kill"))?;
        let status = self.child.wait().map_err(io("waiting for the node"))?;
        match status.success() {
            true => Ok(()),
            false => Err(BenchError::NodeFailed(status)),
        }
    }
}

impl Drop for NodeProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// VmRSS of a process, in kB.
pub fn rss_kb(pid: u32) -> Option<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

/// /proc/loadavg's 1, 5 and 15 minute figures: other work on the machine shows in every figure.
pub fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

/// The pair every measurement sends, at `stamp`.
fn bench_pair(stamp: Time) -> (PoseStamped, ObjectBox) {
    example_pair([0.05, -0.02, -0.5], [0.2, -0.4, 0.1], stamp, "camera")
}

/// What a paced run gave.
#[derive(Debug, Clone)]
pub struct Paced {
    pub sent: u64,
    pub answered: u64,
    pub send_rate: f64,
    pub p50: Duration,
    pub p99: Duration,
}

/// (seconds since the start, VmRSS in kB) of the node process.
pub type RssSamples = Arc<Mutex<Vec<(f64, u64)>>>;

fn runtime() -> Result<tokio::runtime::Runtime, BenchError> {
    tokio::runtime::Builder::new_current_thread().enable_all().build().map_err(io("async runtime"))
}

/// How long a latency probe waits for its answer.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(2);

/// The benchmark's side of the graph: the measured client (its markers drained on a thread, as a
/// visualiser takes them) and, for mixed readers, a best-effort watcher beside it.
pub struct BenchClient {
    client: NodeClient,
    markers: Option<Drain>,
    watcher: Option<OutputWatcher>,
    /// Stamps only increase over the client's life (1 ms apart from 1000 s on, after the probes).
    next_stamp_ns: Mutex<i64>,
}

impl BenchClient {
    pub fn new(
        domain: u16,
        take_markers: bool,
        readers: OutputReaders,
    ) -> Result<BenchClient, BenchError> {
        let topics = ClientTopics::in_namespace("/");
        let best_effort = || reliable(10).reliability_best_effort();
        let measured_qos = match readers {
            OutputReaders::BestEffort => best_effort(),
            OutputReaders::Reliable | OutputReaders::Mixed => reliable(10),
        };
        let mut client =
            NodeClient::new(domain, &topics, reliable(10), measured_qos, take_markers)?;
        let markers = client.markers.take().map(Drain::start);
        let watcher = match readers {
            OutputReaders::Mixed => Some(OutputWatcher::new(domain, &topics, best_effort())?),
            _ => None,
        };
        let bench = BenchClient {
            client,
            markers,
            watcher,
            next_stamp_ns: Mutex::new(1000 * 1_000_000_000),
        };
        bench.client.warm_up(bench_pair)?;
        Ok(bench)
    }

    /// MarkerArrays the measured client has taken.
    pub fn markers_seen(&self) -> u64 {
        self.markers.as_ref().map_or(0, Drain::seen)
    }

    /// HandGraspArrays and MarkerArrays the best-effort watcher has taken, when there is one.
    pub fn watcher_seen(&self) -> Option<(u64, u64)> {
        self.watcher.as_ref().map(|w| (w.hands.seen(), w.markers.seen()))
    }

    fn send(&self, t: Time) -> Result<(), BenchError> {
        let (p, b) = bench_pair(t);
        Ok(self.client.send(&p, &b)?)
    }

    /// `n` fresh stamps `step_ns` apart, after every stamp used before.
    fn stamps(&self, n: u64, step_ns: i64) -> i64 {
        let mut next = lock_unpoisoned(&self.next_stamp_ns);
        let first = *next;
        *next += (n as i64 + 1) * step_ns;
        first
    }

    /// One pair at a time, each sent after the previous answer; the sorted latencies.
    pub fn latencies(&self, pairs: usize) -> Result<Vec<Duration>, BenchError> {
        let first = self.stamps(pairs as u64, 1_000_000);
        let mut out = Vec::with_capacity(pairs);
        runtime()?.block_on(async {
            let stream = self.client.hands.async_stream();
            futures::pin_mut!(stream);
            for i in 0..pairs {
                let t = Time::from_nanos(first + (i as i64 + 1) * 1_000_000);
                let sent = Instant::now();
                self.send(t)?;
                let wait = tokio::time::timeout(ANSWER_TIMEOUT, async {
                    while let Some(r) = stream.next().await {
                        if matches!(&r, Ok((m, _)) if m.header.stamp == t) {
                            return true;
                        }
                    }
                    false
                });
                match wait.await {
                    Ok(true) => out.push(sent.elapsed()),
                    _ => return Err(BenchError::Timeout { stamp: t, timeout: ANSWER_TIMEOUT }),
                }
                // a short gap, as between camera frames
                tokio::time::sleep(Duration::from_micros(500)).await;
            }
            Ok(())
        })?;
        out.sort();
        Ok(out)
    }

    /// Pairs at `rate` per second for `length`, stamped as a sensor at that rate stamps them;
    /// counts the answers (waiting 2 s for stragglers). With `memory`, samples that process's
    /// VmRSS every second into it as (seconds, kB).
    pub fn paced(
        &self,
        rate: u32,
        length: Duration,
        memory: Option<(u32, RssSamples)>,
    ) -> Result<Paced, BenchError> {
        let count = (length.as_secs_f64() * rate as f64).round() as u64;
        let stamp_step = 1_000_000_000 / rate.max(1) as i64;
        let first = self.stamps(count, stamp_step);
        let period = Duration::from_secs_f64(1.0 / rate.max(1) as f64);
        let sent_at: Mutex<Vec<Instant>> = Mutex::new(Vec::with_capacity(count as usize));
        let done = AtomicBool::new(false);
        let rt = runtime()?;
        let (answered, mut latencies, send_rate) =
            std::thread::scope(|scope| -> Result<(u64, Vec<Duration>, f64), BenchError> {
                let sender = scope.spawn(|| -> Result<f64, BenchError> {
                    let start = Instant::now();
                    let mut last_rss = f64::NEG_INFINITY;
                    for i in 0..count {
                        wait_until(start + period * i as u32);
                        lock_unpoisoned(&sent_at).push(Instant::now());
                        self.send(Time::from_nanos(first + (i as i64 + 1) * stamp_step))?;
                        if let Some((pid, samples)) = &memory {
                            let t = start.elapsed().as_secs_f64();
                            if t - last_rss >= 1.0 {
                                last_rss = t;
                                if let Some(kb) = rss_kb(*pid) {
                                    lock_unpoisoned(samples).push((t, kb));
                                }
                            }
                        }
                    }
                    let rate = count as f64 / start.elapsed().as_secs_f64();
                    done.store(true, Ordering::SeqCst);
                    Ok(rate)
                });
                let (answered, latencies) = rt.block_on(async {
                    let stream = self.client.hands.async_stream();
                    futures::pin_mut!(stream);
                    let mut answered = 0u64;
                    let mut latencies = Vec::with_capacity(count as usize);
                    let mut done_at: Option<Instant> = None;
                    loop {
                        if done.load(Ordering::SeqCst) {
                            let d = *done_at.get_or_insert_with(Instant::now);
                            if answered == count || d.elapsed() > ANSWER_TIMEOUT {
                                break;
                            }
                        }
                        if let Ok(Some(Ok((m, _)))) =
                            tokio::time::timeout(Duration::from_millis(50), stream.next()).await
                        {
                            let k = (m.header.stamp.as_nanos() - first) / stamp_step - 1;
                            if (0..count as i64).contains(&k) {
                                answered += 1;
                                if let Some(at) = lock_unpoisoned(&sent_at).get(k as usize) {
                                    latencies.push(at.elapsed());
                                }
                            }
                        }
                    }
                    (answered, latencies)
                });
                let rate = sender.join().map_err(|_| BenchError::SenderPanicked)??;
                Ok((answered, latencies, rate))
            })?;
        latencies.sort();
        let pick =
            |p| if latencies.is_empty() { Duration::ZERO } else { percentile(&latencies, p) };
        Ok(Paced { sent: count, answered, send_rate, p50: pick(50.0), p99: pick(99.0) })
    }
}

/// Sleeps until shortly before `due`, then spins: a paced sender's send times stay within a few
/// microseconds of the schedule.
fn wait_until(due: Instant) {
    while Instant::now() < due {
        let left = due - Instant::now();
        if left > Duration::from_micros(200) {
            std::thread::sleep(left - Duration::from_micros(100));
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Memory over a paced run, from its samples.
#[derive(Debug, Clone)]
pub struct MemoryFigures {
    pub start_mb: f64,
    pub end_mb: f64,
    pub peak_mb: f64,
    /// Growth over the second half of the run.
    pub last_half_growth_mb: f64,
    /// (seconds, MB) every 10 s.
    pub series: Vec<(f64, f64)>,
}

impl MemoryFigures {
    /// `None` with fewer than two samples.
    pub fn of(samples: &[(f64, u64)], seconds: f64) -> Option<MemoryFigures> {
        if samples.len() < 2 {
            return None;
        }
        let (first, last) = (samples[0].1, samples[samples.len() - 1].1);
        let mb = |kb: u64| kb as f64 / 1024.0;
        let at = |t: f64| samples.iter().find(|s| s.0 >= t).map_or(first, |s| s.1);
        Some(MemoryFigures {
            start_mb: mb(first),
            end_mb: mb(last),
            peak_mb: mb(samples.iter().map(|s| s.1).max()?),
            last_half_growth_mb: mb(last) - mb(at(seconds / 2.0)),
            series: samples.iter().step_by(10).map(|s| (s.0, mb(s.1))).collect(),
        })
    }

    pub fn growth_mb(&self) -> f64 {
        self.end_mb - self.start_mb
    }
}

/// A model directory for the benchmark: `model`, or with `synthetic` a random model of the default
/// architecture (the same decoding cost) written to a temporary directory for this run.
pub fn model_dir(model: &Path, synthetic: bool) -> Result<PathBuf, BenchError> {
    if !synthetic {
        return Ok(model.to_path_buf());
    }
    let dir = std::env::temp_dir().join(format!("gpg_bench_node_model_{}", std::process::id()));
    crate::model_dir::synthetic::save_synthetic_model(&dir, 1)?;
    Ok(dir)
}

/// A perception stack's side of the node: Detection3DArray messages of `objects` detections in,
/// grasp/detection_grasps out, one message at a time.
pub struct DetectionBench {
    publisher: ros2_client::Publisher<Detection3DArray>,
    answers: ros2_client::Subscription<DetectionGrasps>,
    objects: usize,
    _node: ros2_client::Node,
    _context: ros2_client::Context,
}

impl DetectionBench {
    pub fn new(domain: u16, objects: usize) -> Result<DetectionBench, BenchError> {
        let dds = |e: String| BenchError::Client(ClientError::Dds(e));
        let context = crate::ros::graph::context::dds_context(domain, true)
            .map_err(|e| dds(e.to_string()))?;
        let options =
            ros2_client::NodeOptions::new().enable_rosout(false).start_parameter_services(false);
        let mut node = context
            .new_node(
                ros2_client::NodeName::new("/", "detection_bench")
                    .map_err(|e| dds(format!("{e:?}")))?,
                options,
            )
            .map_err(|e| dds(format!("{e:?}")))?;
        let qos = reliable(10);
        let topic = |name: &str, t| {
            node.create_topic(&ros2_client::Name::parse(name).expect("a valid name"), t, &qos)
                .map_err(|e| dds(format!("{e:?}")))
        };
        let (det_t, ans_t) = (
            topic("/object/detections", type_names::detection_3d_array())?,
            topic("/grasp/detection_grasps", type_names::detection_grasps())?,
        );
        let publisher =
            node.create_publisher(&det_t, Some(qos.clone())).map_err(|e| dds(format!("{e:?}")))?;
        let answers = node
            .create_subscription(&ans_t, Some(qos.clone()))
            .map_err(|e| dds(format!("{e:?}")))?;
        let bench = DetectionBench { publisher, answers, objects, _node: node, _context: context };
        bench.warm_up()?;
        Ok(bench)
    }

    /// `objects` boxes side by side, 12 cm apart, 60 cm in front of an OpenGL camera.
    fn message(&self, stamp: Time) -> Detection3DArray {
        let detections = (0..self.objects)
            .map(|i| {
                let mut d = Detection3D { id: format!("object_{i}"), ..Default::default() };
                d.bbox.center.position =
                    Point { x: 0.12 * i as f64 - 0.06 * self.objects as f64, y: 0.0, z: -0.6 };
                d.bbox.center.orientation.w = 1.0;
                d.bbox.size = Vector3 { x: 0.06, y: 0.2, z: 0.06 };
                d
            })
            .collect();
        Detection3DArray { header: Header { stamp, frame_id: "camera".into() }, detections }
    }

    fn wait_for(&self, stamp: Time, timeout: Duration) -> bool {
        let start = Instant::now();
        while start.elapsed() < timeout {
            match self.answers.take() {
                Ok(Some((m, _))) if m.header.stamp == stamp => return true,
                Ok(Some(_)) => {}
                _ => std::thread::sleep(Duration::from_micros(50)),
            }
        }
        false
    }

    fn warm_up(&self) -> Result<(), BenchError> {
        for k in 1..=PROBE_LIMIT {
            let t = Time::new(k as i32, 0);
            self.publisher
                .publish(self.message(t))
                .map_err(|e| BenchError::Client(ClientError::Dds(format!("{e:?}"))))?;
            if self.wait_for(t, Duration::from_millis(250)) {
                return Ok(());
            }
        }
        Err(BenchError::Client(ClientError::NoAnswer(PROBE_LIMIT)))
    }

    /// One array at a time, each sent after the previous answer; the sorted latencies.
    pub fn latencies(&self, messages: usize) -> Result<Vec<Duration>, BenchError> {
        let mut out = Vec::with_capacity(messages);
        for i in 0..messages {
            let t = Time::from_nanos(1000 * 1_000_000_000 + (i as i64 + 1) * 1_000_000);
            let sent = Instant::now();
            self.publisher
                .publish(self.message(t))
                .map_err(|e| BenchError::Client(ClientError::Dds(format!("{e:?}"))))?;
            if !self.wait_for(t, ANSWER_TIMEOUT) {
                return Err(BenchError::Timeout { stamp: t, timeout: ANSWER_TIMEOUT });
            }
            out.push(sent.elapsed());
            std::thread::sleep(Duration::from_micros(500));
        }
        out.sort_unstable();
        Ok(out)
    }
}
