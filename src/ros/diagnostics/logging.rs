//! The node's log: tracing to stderr and, for this crate's events, to /rosout; and rate-limited
//! warnings so that a flood of bad input cannot flood the log.
//!
//! The tracing subscriber is process-wide and installed once; the level is a global that each node
//! start sets, so it can follow the `log_level` parameter. Other crates (RustDDS, ros2-client) log
//! at warn and above, unless `RUST_LOG` says otherwise.

use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, AtomicU8, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use ros2_client::builtin_interfaces::Time as RosTime;
use ros2_client::{Log, Publisher};
use tracing::field::{Field, Visit};
use tracing::{Event, Level, Metadata, Subscriber};
use tracing_subscriber::filter::{dynamic_filter_fn, EnvFilter};
use tracing_subscriber::layer::{Context, Layer, SubscriberExt};
use tracing_subscriber::util::SubscriberInitExt;

use crate::locks::lock_unpoisoned;
use crate::ros::params::LogLevel;

const OWN_TARGET: &str = "grasp_pose_gen";

static LEVEL: AtomicU8 = AtomicU8::new(level_rank(Level::INFO));

/// Higher is more severe.
const fn level_rank(l: Level) -> u8 {
    match l {
        Level::TRACE => 0,
        Level::DEBUG => 1,
        Level::INFO => 2,
        Level::WARN => 3,
        Level::ERROR => 4,
    }
}

fn own_event_enabled(meta: &Metadata<'_>) -> bool {
    meta.target().starts_with(OWN_TARGET)
        && level_rank(*meta.level()) >= LEVEL.load(Ordering::Relaxed)
}

/// Installs the process-wide subscriber (once) and sets the level of this crate's events.
pub fn init(level: LogLevel) {
    LEVEL.store(level_rank(level.tracing_level()), Ordering::Relaxed);
    static INSTALLED: OnceLock<()> = OnceLock::new();
    INSTALLED.get_or_init(|| {
        let colour = std::io::IsTerminal::is_terminal(&std::io::stderr());
        let stderr = tracing_subscriber::fmt::layer()
            .with_writer(std::io::stderr)
            .with_target(false)
            .with_ansi(colour);
        // filters read the level at each event, not once per call site, so that `init` can change it
        let result = match std::env::var("RUST_LOG") {
            Ok(spec) => tracing_subscriber::registry()
                .with(stderr.with_filter(EnvFilter::new(spec)))
                .with(RosoutLayer.with_filter(dynamic_filter_fn(|m, _| own_event_enabled(m))))
                .try_init(),
            Err(_) => {
                // RustDDS warns about routine transport events (datagram sizes, peers reachable
                // only over loopback): its errors are kept, the rest of it is noise in a node's log
                let filter = dynamic_filter_fn(|m, _| {
                    let quietest =
                        if m.target().starts_with("rustdds") { Level::ERROR } else { Level::WARN };
                    own_event_enabled(m)
                        || (!m.target().starts_with(OWN_TARGET) && *m.level() <= quietest)
                });
                tracing_subscriber::registry()
                    .with(stderr.with_filter(filter))
                    .with(RosoutLayer.with_filter(dynamic_filter_fn(|m, _| own_event_enabled(m))))
                    .try_init()
            }
        };
        // another subscriber already installed (a test harness): keep it
        drop(result);
    });
}

type RosoutWriter = Arc<Option<Publisher<Log>>>;

struct Sink {
    id: u64,
    writer: RosoutWriter,
    logger_name: String,
}

fn sinks() -> &'static Mutex<Vec<Sink>> {
    static SINKS: OnceLock<Mutex<Vec<Sink>>> = OnceLock::new();
    SINKS.get_or_init(|| Mutex::new(Vec::new()))
}

/// Keeps a node's /rosout writer receiving this crate's events; unregisters on drop.
pub struct RosoutRegistration(u64);

/// Sends this crate's events to the node's /rosout (`writer` from `RosoutRaw::rosout_writer`).
/// `logger_name` is the node's logger name as rcl forms it (`ns.node`).
pub fn register_rosout(writer: RosoutWriter, logger_name: String) -> RosoutRegistration {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let id = NEXT.fetch_add(1, Ordering::Relaxed);
    lock_unpoisoned(sinks()).push(Sink { id, writer, logger_name });
    RosoutRegistration(id)
}

impl Drop for RosoutRegistration {
    fn drop(&mut self) {
        lock_unpoisoned(sinks()).retain(|s| s.id != self.0);
    }
}

/// The rcl logger name of a node: its fully qualified name with dots, without the leading one.
pub fn logger_name(node_fqn: &str) -> String {
    node_fqn.trim_start_matches('/').replace('/', ".")
}

struct RosoutLayer;

#[derive(Default)]
struct MessageText(String);

impl Visit for MessageText {
    fn record_debug(&mut self, field: &Field, value: &dyn std::fmt::Debug) {
        use std::fmt::Write;
        if field.name() == "message" {
            let _ = write!(self.0, "{value:?}");
        } else {
            let _ = write!(self.0, " {}={value:?}", field.name());
        }
    }

    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.0.push_str(value);
        } else {
            self.0.push_str(&format!(" {}={value}", field.name()));
        }
    }
}

fn rosout_level(l: Level) -> u8 {
    match l {
        Level::TRACE | Level::DEBUG => Log::DEBUG,
        Level::INFO => Log::INFO,
        Level::WARN => Log::WARN,
        Level::ERROR => Log::ERROR,
    }
}

impl<S: Subscriber> Layer<S> for RosoutLayer {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let mut text = MessageText::default();
        event.record(&mut text);
        let meta = event.metadata();
        let sinks = lock_unpoisoned(sinks());
        for sink in sinks.iter() {
            if let Some(writer) = sink.writer.as_ref() {
                let log = Log {
                    stamp: RosTime::now(),
                    level: rosout_level(*meta.level()),
                    name: sink.logger_name.clone(),
                    msg: text.0.clone(),
                    file: meta.file().unwrap_or("").to_string(),
                    function: meta.module_path().unwrap_or("").to_string(),
                    line: meta.line().unwrap_or(0),
                };
                // a failed log write has nowhere to be reported but stderr, which has the event already
                let _ = writer.publish(log);
            }
        }
    }
}

/// At most one warning per topic and reason per this long.
pub const WARN_INTERVAL: Duration = Duration::from_secs(2);

/// At most one warning per key per interval; the ones held back are counted and reported with the
/// next one that gets through.
pub struct WarnLimiter {
    interval: Duration,
    last: HashMap<String, (Instant, u64)>,
}

impl WarnLimiter {
    pub fn new(interval: Duration) -> Self {
        Self { interval, last: HashMap::new() }
    }

    /// `Some(warnings held back since the last one)` when a warning for `key` may be logged now.
    pub fn allow(&mut self, key: &str, now: Instant) -> Option<HeldBack> {
        match self.last.get_mut(key) {
            Some((at, held)) if now.duration_since(*at) < self.interval => {
                *held += 1;
                None
            }
            Some((at, held)) => {
                let n = *held;
                (*at, *held) = (now, 0);
                Some(HeldBack(n))
            }
            None => {
                self.last.insert(key.to_string(), (now, 0));
                Some(HeldBack(0))
            }
        }
    }
}

/// How many warnings like the one being logged were held back since the last; displayed as the
/// warning's suffix (nothing when none were).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HeldBack(pub u64);

impl std::fmt::Display for HeldBack {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.0 {
            0 => Ok(()),
            n => write!(f, " ({n} more like it held back)"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn warnings_are_rate_limited_per_key() {
        let mut l = WarnLimiter::new(Duration::from_secs(1));
        let t0 = Instant::now();
        assert_eq!(l.allow("a", t0), Some(HeldBack(0)));
        assert_eq!(l.allow("a", t0 + Duration::from_millis(10)), None);
        assert_eq!(l.allow("a", t0 + Duration::from_millis(20)), None);
        assert_eq!(l.allow("b", t0 + Duration::from_millis(20)), Some(HeldBack(0)));
        assert_eq!(l.allow("a", t0 + Duration::from_millis(1100)), Some(HeldBack(2)));
        assert_eq!(l.allow("a", t0 + Duration::from_millis(1200)), None);
    }

    #[test]
    fn held_back_warnings_are_a_suffix() {
        assert_eq!(format!("w{}", HeldBack(0)), "w");
        assert_eq!(format!("w{}", HeldBack(3)), "w (3 more like it held back)");
    }

    #[test]
    fn logger_names_follow_rcl() {
        assert_eq!(logger_name("/grasp_pose_gen"), "grasp_pose_gen");
        assert_eq!(logger_name("/robot/gen"), "robot.gen");
    }
}
