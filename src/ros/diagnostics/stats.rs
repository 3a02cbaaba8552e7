//! The node's counters and decode timings, and the periodic stats line.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use super::reasons::{DropReason, Reason, Source};
use crate::locks::lock_unpoisoned;

/// Everything the node counts, since start-up.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Counters {
    pub received_pose: u64,
    pub received_box: u64,
    pub paired: u64,
    pub received_detections: u64,
    pub service_requests: u64,
    /// Service requests answered with success false.
    pub service_failures: u64,
    /// Answers published (every topic input) and service requests answered.
    pub published: u64,
    /// Answers whose markers were drawn: those `markers_max_rate` admits while grasp/markers has a
    /// reader (none are drawn for nobody).
    pub markers_drawn: u64,
    /// Objects whose answer is short because too few draws lay in the approach cone.
    pub cone_short: u64,
    /// Inputs rejected, by where they came from and why.
    pub invalid: BTreeMap<(Source, Reason), u64>,
    pub dropped: BTreeMap<DropReason, u64>,
    /// Poses whose quaternion was normalised (answered, with a warning).
    pub normalised_quaternions: u64,
    /// Jumps back in time beyond `time_jump_threshold` (each dropped the old timeline's waiting messages).
    pub time_jumps: u64,
    pub publish_errors: u64,
}

impl Counters {
    pub fn invalid_total(&self) -> u64 {
        self.invalid.values().sum()
    }

    pub fn dropped_total(&self) -> u64 {
        self.dropped.values().sum()
    }

    /// Rejections of one reason over both topics.
    pub fn invalid_for(&self, reason: Reason) -> u64 {
        self.invalid.iter().filter(|((_, r), _)| *r == reason).map(|(_, n)| n).sum()
    }

    pub fn dropped_for(&self, reason: DropReason) -> u64 {
        self.dropped.get(&reason).copied().unwrap_or(0)
    }

    pub fn count_invalid(&mut self, source: Source, reason: Reason) {
        *self.invalid.entry((source, reason)).or_default() += 1;
    }

    pub fn count_dropped(&mut self, reason: DropReason) {
        *self.dropped.entry(reason).or_default() += 1;
    }
}

/// Decode times of the current stats period.
#[derive(Debug, Clone, Default)]
pub struct Timings {
    micros: Vec<u32>,
}

/// Caps the memory of one period's timings; at 10 kHz for 10 s it still holds every sample.
const MAX_TIMINGS: usize = 100_000;

impl Timings {
    pub fn record(&mut self, d: Duration) {
        if self.micros.len() < MAX_TIMINGS {
            self.micros.push(d.as_micros().min(u32::MAX as u128) as u32);
        }
    }

    pub fn len(&self) -> usize {
        self.micros.len()
    }

    pub fn is_empty(&self) -> bool {
        self.micros.is_empty()
    }

    /// (p50, p99) in milliseconds, nearest-rank.
    pub fn percentiles_ms(&self) -> Option<(f64, f64)> {
        let mut v = self.micros.clone();
        if v.is_empty() {
            return None;
        }
        v.sort_unstable();
        Some((percentile(&v, 50.0) as f64 / 1000.0, percentile(&v, 99.0) as f64 / 1000.0))
    }

    pub fn clear(&mut self) {
        self.micros.clear();
    }
}

/// Nearest-rank percentile of sorted values.
pub fn percentile<T: Copy>(sorted: &[T], p: f64) -> T {
    let rank = ((p / 100.0) * sorted.len() as f64).ceil() as usize;
    sorted[rank.clamp(1, sorted.len()) - 1]
}

fn breakdown<K>(map: &BTreeMap<K, u64>, name: impl Fn(&K) -> String) -> String {
    if map.is_empty() {
        return String::new();
    }
    let parts: Vec<String> = map.iter().map(|(k, n)| format!("{}={n}", name(k))).collect();
    format!(" ({})", parts.join(" "))
}

/// The worker's timings of one stats period.
#[derive(Debug, Clone, Default)]
pub struct PeriodTimings {
    /// Latents and the decoder batch.
    pub decode: Timings,
    /// Refinement, quality, scores and selection.
    pub quality: Timings,
    /// Output frame, gripper grasps and building the answer.
    pub gripper: Timings,
    /// Publishing the HandGraspArray.
    pub publish: Timings,
    /// Building and publishing the MarkerArray (after the hands are out).
    pub markers: Timings,
}

impl PeriodTimings {
    pub fn clear(&mut self) {
        self.decode.clear();
        self.quality.clear();
        self.gripper.clear();
        self.publish.clear();
        self.markers.clear();
    }
}

/// One line: the totals so far, and the worker's timings of the last period.
pub fn stats_line(c: &Counters, t: &PeriodTimings) -> String {
    let timing = |name: &str, t: &Timings| match t.percentiles_ms() {
        Some((p50, p99)) => format!("{name} p50={p50:.2}ms p99={p99:.2}ms"),
        None => format!("{name}: none"),
    };
    format!(
        "stats: received pose={} box={} detections={} service={} | paired={} | invalid={}{} | dropped={}{} | time_jumps={} | cone_short={} | service_failures={} | published={}{} | markers_drawn={} | {}, {}, {}, {}, {} (n={} this period)",
        c.received_pose,
        c.received_box,
        c.received_detections,
        c.service_requests,
        c.paired,
        c.invalid_total(),
        breakdown(&c.invalid, |(s, r)| format!("{}:{}", s.name(), r.name())),
        c.dropped_total(),
        breakdown(&c.dropped, |r| r.name().to_string()),
        c.time_jumps,
        c.cone_short,
        c.service_failures,
        c.published,
        if c.publish_errors > 0 { format!(" (publish errors {})", c.publish_errors) } else { String::new() },
        c.markers_drawn,
        timing("decode", &t.decode),
        timing("quality", &t.quality),
        timing("gripper", &t.gripper),
        timing("publish", &t.publish),
        timing("markers", &t.markers),
        t.decode.len(),
    )
}

/// What the receive loop and the decode worker both record: the counters since start-up and the
/// timings of the current stats period.
#[derive(Debug, Default)]
pub struct NodeStats {
    pub counters: Counters,
    pub timings: PeriodTimings,
    /// Input accepted to answer handed to DDS, per answer, since the last /diagnostics report.
    pub latency: Timings,
    /// When the decode worker took the input it is on, if it is on one.
    pub decoding_since: Option<Instant>,
}

/// The node's one [`NodeStats`], shared by the receive loop and the decode worker.
#[derive(Debug, Clone, Default)]
pub struct SharedStats(Arc<Mutex<NodeStats>>);

impl SharedStats {
    /// The stats, locked; a panic elsewhere does not stop the counting.
    pub fn lock(&self) -> MutexGuard<'_, NodeStats> {
        lock_unpoisoned(&self.0)
    }

    /// Logs the stats line and starts a new period.
    pub fn log_period(&self) {
        let mut s = self.lock();
        tracing::info!("{}", stats_line(&s.counters, &s.timings));
        s.timings.clear();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_are_nearest_rank() {
        let v: Vec<u32> = (1..=100).collect();
        assert_eq!(percentile(&v, 50.0), 50);
        assert_eq!(percentile(&v, 99.0), 99);
        assert_eq!(percentile(&[7], 99.0), 7);
        let mut t = Timings::default();
        assert_eq!(t.percentiles_ms(), None);
        for us in [1000, 2000, 3000] {
            t.record(Duration::from_micros(us));
        }
        assert_eq!(t.percentiles_ms(), Some((2.0, 3.0)));
    }

    #[test]
    fn the_line_names_every_count() {
        let mut c = Counters {
            received_pose: 5,
            received_box: 4,
            paired: 3,
            published: 2,
            ..Default::default()
        };
        c.count_invalid(Source::Pose, Reason::ZeroQuaternion);
        c.count_invalid(Source::Box, Reason::NonFinite);
        c.count_dropped(DropReason::UnpairedTimeout);
        let line = stats_line(&c, &PeriodTimings::default());
        for part in [
            "pose=5",
            "box=4",
            "paired=3",
            "invalid=2",
            "pose:zero_quaternion=1",
            "box:non_finite=1",
            "dropped=1 (unpaired_timeout=1)",
            "time_jumps=0",
            "published=2",
        ] {
            assert!(line.contains(part), "{part} missing from {line}");
        }
        assert_eq!(c.invalid_for(Reason::NonFinite), 1);
    }
}
