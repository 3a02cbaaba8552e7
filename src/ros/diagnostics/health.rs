//! The node's health over one period, as a diagnostic_updater task reports it on `/diagnostics`:
//! a level, a one-line message, and key-value pairs. Plain data in, plain data out; the node
//! publishes it ([`status`] makes the message).
//!
//! The levels:
//! - ERROR: the decode worker has been on one input longer than [`Thresholds::stuck_after`];
//! - WARN: inputs were dropped in the period (any [`DropReason`]), or went unanswered for want of
//!   a transform (`no_transform`), or the answers' p99 latency passed
//!   [`Thresholds::max_latency`];
//! - OK otherwise, whether or not inputs came.

use std::time::{Duration, Instant};

use super::reasons::{DropReason, Reason};
use super::stats::{Counters, NodeStats};
use crate::ros::msgs::{DiagnosticStatus, KeyValue};

/// How bad it is, in diagnostic_msgs' order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Level {
    Ok,
    Warn,
    Error,
}

impl Level {
    /// The `DiagnosticStatus.level` byte.
    pub fn byte(self) -> u8 {
        match self {
            Level::Ok => DiagnosticStatus::OK,
            Level::Warn => DiagnosticStatus::WARN,
            Level::Error => DiagnosticStatus::ERROR,
        }
    }
}

/// What stays the same from one report to the next: the node and how it serves.
#[derive(Debug, Clone)]
pub struct Identity {
    /// The node's fully qualified name; the status is named "<this>: grasp generation".
    pub node: String,
    pub hardware_id: String,
    pub kernel: String,
    pub decode_threads: usize,
    pub model_path: String,
    pub model_sha256: String,
    pub model_id: String,
    /// The most samples each output writer keeps (`output_max_samples`).
    pub output_max_samples: usize,
}

/// When a period's figures turn the level.
#[derive(Debug, Clone, Copy)]
pub struct Thresholds {
    /// WARN when the period's p99 latency (input accepted to answer handed to DDS) is above this.
    pub max_latency: Duration,
    /// ERROR when the worker has been decoding one input for longer than this.
    pub stuck_after: Duration,
}

/// What the node saw in one period.
#[derive(Debug, Clone)]
pub struct Period<'a> {
    /// The counters now, and at the start of the period.
    pub counters: &'a Counters,
    pub before: &'a Counters,
    pub length: Duration,
    /// p50 and p99 (ms) of the period's answers, input accepted to answer handed to DDS.
    pub latency_ms: Option<(f64, f64)>,
    pub queue_depth: usize,
    /// How long the worker has been on its current input, if it is on one.
    pub decoding_for: Option<Duration>,
    /// The lifecycle state the node is in.
    pub state: &'a str,
}

/// One period's judgement.
#[derive(Debug, Clone, PartialEq)]
pub struct Health {
    pub level: Level,
    pub message: String,
    pub values: Vec<(String, String)>,
}

/// Judges a period.
pub fn assess(period: &Period<'_>, identity: &Identity, thresholds: &Thresholds) -> Health {
    let (now, before) = (period.counters, period.before);
    let dropped = now.dropped_total() - before.dropped_total();
    let no_transform =
        now.invalid_for(Reason::NoTransform) - before.invalid_for(Reason::NoTransform);
    let answered = now.published - before.published;
    let mut problems = Vec::new();
    let mut level = Level::Ok;
    if let Some(busy) = period.decoding_for.filter(|d| *d > thresholds.stuck_after) {
        level = Level::Error;
        problems.push(format!("the decode worker has been on one input for {:.1} s", secs(busy)));
    }
    if dropped > 0 {
        level = level.max(Level::Warn);
        problems.push(format!("{dropped} inputs dropped"));
    }
    if no_transform > 0 {
        level = level.max(Level::Warn);
        problems.push(format!("{no_transform} inputs without a transform"));
    }
    if let Some((_, p99)) = period.latency_ms.filter(|(_, p99)| *p99 > ms(thresholds.max_latency)) {
        level = level.max(Level::Warn);
        problems
            .push(format!("p99 latency {p99:.1} ms above {:.1} ms", ms(thresholds.max_latency)));
    }
    let message = match (problems.is_empty(), answered) {
        (false, _) => problems.join("; "),
        (true, 0) => "no input in the period".to_string(),
        (true, n) => format!("answered {n} inputs"),
    };
    Health { level, message, values: values(period, identity, answered) }
}

fn values(period: &Period<'_>, identity: &Identity, answered: u64) -> Vec<(String, String)> {
    let (now, before) = (period.counters, period.before);
    let inputs = |c: &Counters| c.paired + c.received_detections + c.service_requests;
    let rate = (inputs(now) - inputs(before)) as f64 / secs(period.length).max(1e-9);
    let mut v = vec![
        ("lifecycle_state".to_string(), period.state.to_string()),
        ("answered_in_period".into(), answered.to_string()),
        ("answered_total".into(), now.published.to_string()),
        ("input_rate_hz".into(), format!("{rate:.2}")),
        ("queue_depth".into(), period.queue_depth.to_string()),
    ];
    let (p50, p99) = match period.latency_ms {
        Some((p50, p99)) => (format!("{p50:.3}"), format!("{p99:.3}")),
        None => ("none".into(), "none".into()),
    };
    v.push(("latency_p50_ms".into(), p50));
    v.push(("latency_p99_ms".into(), p99));
    for reason in DropReason::ALL {
        let (n, n0) = (now.dropped_for(reason), before.dropped_for(reason));
        v.push((format!("dropped_{}", reason.name()), format!("{} ({} in period)", n, n - n0)));
    }
    for reason in Reason::ALL {
        let (n, n0) = (now.invalid_for(reason), before.invalid_for(reason));
        v.push((format!("invalid_{}", reason.name()), format!("{} ({} in period)", n, n - n0)));
    }
    v.extend([
        ("service_failures".into(), now.service_failures.to_string()),
        ("kernel".into(), identity.kernel.clone()),
        ("decode_threads".into(), identity.decode_threads.to_string()),
        ("model_path".into(), identity.model_path.clone()),
        ("model_sha256".into(), identity.model_sha256.clone()),
        ("model_id".into(), identity.model_id.clone()),
        ("output_max_samples".into(), identity.output_max_samples.to_string()),
    ]);
    v
}

/// The `DiagnosticStatus` of a judgement, named as diagnostic_updater names a task.
pub fn status(health: &Health, identity: &Identity) -> DiagnosticStatus {
    DiagnosticStatus {
        level: health.level.byte(),
        name: format!("{}: grasp generation", identity.node.trim_start_matches('/')),
        message: health.message.clone(),
        hardware_id: identity.hardware_id.clone(),
        values: health
            .values
            .iter()
            .map(|(key, value)| KeyValue { key: key.clone(), value: value.clone() })
            .collect(),
    }
}

/// The report of each period: it remembers where the last one ended.
pub struct Reporter {
    identity: Identity,
    thresholds: Thresholds,
    before: Counters,
    since: Instant,
}

impl Reporter {
    pub fn new(identity: Identity, thresholds: Thresholds, now: Instant) -> Reporter {
        Reporter { identity, thresholds, before: Counters::default(), since: now }
    }

    /// Follows a changed `diagnostics_max_latency`.
    pub fn set_thresholds(&mut self, thresholds: Thresholds) {
        self.thresholds = thresholds;
    }

    /// The status of the period that ends `now`; the next period starts here (its latencies
    /// anew).
    pub fn report(
        &mut self,
        stats: &mut NodeStats,
        queue_depth: usize,
        state: &str,
        now: Instant,
    ) -> DiagnosticStatus {
        let period = Period {
            counters: &stats.counters,
            before: &self.before,
            length: now.saturating_duration_since(self.since),
            latency_ms: stats.latency.percentiles_ms(),
            queue_depth,
            decoding_for: stats.decoding_since.map(|t| now.saturating_duration_since(t)),
            state,
        };
        let health = assess(&period, &self.identity, &self.thresholds);
        stats.latency.clear();
        self.before = stats.counters.clone();
        self.since = now;
        status(&health, &self.identity)
    }
}

fn secs(d: Duration) -> f64 {
    d.as_secs_f64()
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1000.0
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::diagnostics::reasons::Source;

    fn identity() -> Identity {
        Identity {
            node: "/arm/grasp_pose_gen".into(),
            hardware_id: "host".into(),
            kernel: "avx2".into(),
            decode_threads: 2,
            model_path: "models/default".into(),
            model_sha256: "ab12".into(),
            model_id: "default".into(),
            output_max_samples: 256,
        }
    }

    const THRESHOLDS: Thresholds =
        Thresholds { max_latency: Duration::from_millis(50), stuck_after: Duration::from_secs(5) };

    fn judge(now: &Counters, before: &Counters, latency: Option<(f64, f64)>, busy: u64) -> Health {
        let period = Period {
            counters: now,
            before,
            length: Duration::from_secs(1),
            latency_ms: latency,
            queue_depth: 0,
            decoding_for: (busy > 0).then(|| Duration::from_secs(busy)),
            state: "active",
        };
        assess(&period, &identity(), &THRESHOLDS)
    }

    fn value<'a>(h: &'a Health, key: &str) -> &'a str {
        &h.values.iter().find(|(k, _)| k == key).unwrap_or_else(|| panic!("no {key}")).1
    }

    #[test]
    fn a_quiet_or_answering_period_is_ok() {
        let before = Counters::default();
        assert_eq!(judge(&before, &before, None, 0).level, Level::Ok);
        let now = Counters { paired: 10, published: 10, ..Counters::default() };
        let h = judge(&now, &before, Some((1.0, 2.0)), 1);
        assert_eq!((h.level, h.message.as_str()), (Level::Ok, "answered 10 inputs"));
        assert_eq!(value(&h, "input_rate_hz"), "10.00");
        assert_eq!(value(&h, "latency_p99_ms"), "2.000");
    }

    #[test]
    fn drops_missing_transforms_and_slow_answers_in_the_period_warn() {
        let mut before = Counters::default();
        before.count_dropped(DropReason::QueueFull);
        // drops before the period no longer warn
        assert_eq!(judge(&before.clone(), &before, None, 0).level, Level::Ok);
        let mut now = before.clone();
        now.count_dropped(DropReason::QueueFull);
        let h = judge(&now, &before, None, 0);
        assert_eq!((h.level, h.message.as_str()), (Level::Warn, "1 inputs dropped"));
        assert_eq!(value(&h, "dropped_queue_full"), "2 (1 in period)");

        let mut now = before.clone();
        now.count_invalid(Source::Detections, Reason::NoTransform);
        let h = judge(&now, &before, None, 0);
        assert_eq!(h.level, Level::Warn);
        assert!(h.message.contains("without a transform"), "{}", h.message);

        let h = judge(&before, &before, Some((10.0, 60.0)), 0);
        assert_eq!(h.level, Level::Warn);
        assert!(h.message.contains("p99 latency 60.0 ms above 50.0 ms"), "{}", h.message);
    }

    #[test]
    fn a_worker_stuck_on_one_input_is_an_error() {
        let mut before = Counters::default();
        let mut now = before.clone();
        now.count_dropped(DropReason::DecodeBacklog);
        let h = judge(&now, &before, None, 6);
        assert_eq!(h.level, Level::Error);
        assert!(h.message.starts_with("the decode worker has been on one input for 6.0 s"));
        before = now.clone();
        assert_eq!(judge(&now, &before, None, 4).level, Level::Ok);
    }

    #[test]
    fn each_report_covers_the_period_since_the_last() {
        let start = Instant::now();
        let mut reporter = Reporter::new(identity(), THRESHOLDS, start);
        let mut stats = NodeStats::default();
        stats.counters.count_dropped(DropReason::QueueFull);
        stats.latency.record(Duration::from_millis(80));
        let first = reporter.report(&mut stats, 3, "active", start + Duration::from_secs(1));
        assert_eq!(first.level, DiagnosticStatus::WARN, "{first:?}");
        assert!(first.values.iter().any(|kv| kv.key == "queue_depth" && kv.value == "3"));
        let second = reporter.report(&mut stats, 0, "active", start + Duration::from_secs(2));
        assert_eq!(
            (second.level, second.message.as_str()),
            (DiagnosticStatus::OK, "no input in the period")
        );
        stats.decoding_since = Some(start + Duration::from_secs(2));
        let third = reporter.report(&mut stats, 1, "active", start + Duration::from_secs(8));
        assert_eq!(third.level, DiagnosticStatus::ERROR, "{third:?}");
    }

    #[test]
    fn the_status_is_named_as_diagnostic_updater_names_a_task() {
        let before = Counters::default();
        let s = status(&judge(&before, &before, None, 0), &identity());
        assert_eq!(s.name, "arm/grasp_pose_gen: grasp generation");
        assert_eq!((s.level, s.hardware_id.as_str()), (DiagnosticStatus::OK, "host"));
        assert!(s.values.iter().any(|kv| kv.key == "model_sha256" && kv.value == "ab12"));
    }
}
