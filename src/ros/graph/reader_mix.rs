//! Who reads the node's outputs, as discovery shows it.
//!
//! Output topics read by reliable and best-effort subscribers at once (a planner beside a
//! monitoring tool): a reliable RustDDS writer frees a sample at its clean-up only once every
//! matched reader acknowledged it, and a best-effort reader never does, so such a writer keeps
//! `output_max_samples` samples more than it would otherwise: the node says so once per topic.
//! And whether an output has a reader at all, so that markers nobody watches are not drawn.

use std::collections::BTreeSet;
use std::time::{Duration, Instant};

use ros2_client::Context;
use tracing::warn;

/// One discovered reader: its DDS topic name (`rt/grasp/hands`) and whether it is reliable.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DiscoveredReader {
    pub dds_topic: String,
    pub reliable: bool,
}

/// Which outputs have both kinds of reader, as last seen.
#[derive(Debug, Default)]
pub struct ReaderMix {
    /// DDS names of the node's output topics.
    outputs: Vec<String>,
    mixed: BTreeSet<String>,
}

/// The DDS topic name ROS 2 gives a topic (`/grasp/hands` -> `rt/grasp/hands`).
pub fn dds_topic_name(ros_topic: &str) -> String {
    format!("rt/{}", ros_topic.trim_start_matches('/'))
}

impl ReaderMix {
    /// `output_topics`: fully qualified ROS names of the node's outputs.
    pub fn new<'a>(output_topics: impl IntoIterator<Item = &'a str>) -> ReaderMix {
        ReaderMix {
            outputs: output_topics.into_iter().map(dds_topic_name).collect(),
            mixed: BTreeSet::new(),
        }
    }

    /// The outputs (ROS names) that have just come to have reliable and best-effort readers at once;
    /// a topic that stops being mixed is reported again if it becomes mixed later.
    pub fn newly_mixed(&mut self, readers: &[DiscoveredReader]) -> Vec<String> {
        let mut now_mixed = BTreeSet::new();
        for topic in &self.outputs {
            let kinds = readers.iter().filter(|r| &r.dds_topic == topic);
            let (reliable, best_effort) = kinds.fold((false, false), |(r, b), reader| {
                (r || reader.reliable, b || !reader.reliable)
            });
            if reliable && best_effort {
                now_mixed.insert(topic.clone());
            }
        }
        let fresh = now_mixed
            .difference(&self.mixed)
            .map(|t| format!("/{}", t.trim_start_matches("rt/")))
            .collect();
        self.mixed = now_mixed;
        fresh
    }
}

/// Whether anyone reads one output topic, as discovery shows it: for the output that costs the
/// most to make and that nobody may watch (the markers, for RViz). A reader once seen is trusted for
/// [`READERS_TRUSTED_FOR`]; while none is seen, discovery is asked on every call, so that a
/// visualiser that has just subscribed gets the very next output.
#[derive(Debug)]
pub struct TopicReaders {
    dds_topic: String,
    seen_at: Option<Instant>,
}

/// How long a seen reader is trusted before discovery is asked again.
pub const READERS_TRUSTED_FOR: Duration = Duration::from_secs(1);

impl TopicReaders {
    /// `ros_topic`: the output's fully qualified ROS name.
    pub fn new(ros_topic: &str) -> TopicReaders {
        TopicReaders { dds_topic: dds_topic_name(ros_topic), seen_at: None }
    }

    /// Whether the topic has a reader at `now`; `discover` lists the readers discovery knows.
    pub fn any(&mut self, now: Instant, discover: impl FnOnce() -> Vec<DiscoveredReader>) -> bool {
        if self.seen_at.is_some_and(|at| now.saturating_duration_since(at) < READERS_TRUSTED_FOR) {
            return true;
        }
        let seen = discover().iter().any(|r| r.dds_topic == self.dds_topic);
        self.seen_at = seen.then_some(now);
        seen
    }
}

/// Logs once per output topic that reliable and best-effort subscribers read at once, and what it
/// costs (`reader_mix`).
pub fn warn_of_mixed_readers(context: &Context, mix: &mut ReaderMix, output_max_samples: usize) {
    for topic in mix.newly_mixed(&discovered_readers(context)) {
        warn!(
            "{topic}: reliable and best-effort subscribers at once; the writer then keeps up to output_max_samples ({output_max_samples}) answers more, since a best-effort reader never acknowledges (memory, not answers, is what it costs)"
        );
    }
}

/// Every reader discovery knows of, on any topic.
pub fn discovered_readers(context: &Context) -> Vec<DiscoveredReader> {
    context
        .domain_participant()
        .discovered_readers()
        .iter()
        .map(|d| DiscoveredReader {
            dds_topic: d.subscription_topic_data.topic_name().clone(),
            // a reader that announces no reliability is best effort, the DDS default for readers
            reliable: matches!(
                d.subscription_topic_data.qos().reliability(),
                Some(rustdds::policy::Reliability::Reliable { .. })
            ),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reader(topic: &str, reliable: bool) -> DiscoveredReader {
        DiscoveredReader { dds_topic: topic.into(), reliable }
    }

    #[test]
    fn a_topic_is_reported_once_when_both_kinds_read_it_and_again_after_a_pause() {
        let mut mix = ReaderMix::new(["/grasp/hands", "/robot/grasp/markers"]);
        assert_eq!(mix.newly_mixed(&[reader("rt/grasp/hands", true)]), Vec::<String>::new());
        let both = [
            reader("rt/grasp/hands", true),
            reader("rt/grasp/hands", false),
            reader("rt/other", false),
        ];
        assert_eq!(mix.newly_mixed(&both), vec!["/grasp/hands".to_string()]);
        assert_eq!(mix.newly_mixed(&both), Vec::<String>::new(), "once while it lasts");
        assert_eq!(mix.newly_mixed(&[reader("rt/grasp/hands", false)]), Vec::<String>::new());
        assert_eq!(
            mix.newly_mixed(&both),
            vec!["/grasp/hands".to_string()],
            "again after it stopped"
        );
    }

    #[test]
    fn a_topic_has_readers_while_discovery_shows_one_and_a_new_one_counts_at_once() {
        let mut markers = TopicReaders::new("/robot/grasp/markers");
        let t0 = Instant::now();
        let asked = std::cell::Cell::new(0);
        let discover = |readers: Vec<DiscoveredReader>| {
            let asked = &asked;
            move || {
                asked.set(asked.get() + 1);
                readers
            }
        };
        assert!(!markers.any(
            t0,
            discover(vec![reader("rt/grasp/markers", true), reader("rt/robot/grasp/hands", true)])
        ));
        assert!(!markers.any(t0, discover(vec![])), "asked again while none is seen");
        assert!(
            markers.any(t0, discover(vec![reader("rt/robot/grasp/markers", false)])),
            "a new reader counts at once"
        );
        assert_eq!(asked.get(), 3);
        assert!(
            markers.any(t0 + READERS_TRUSTED_FOR / 2, discover(vec![])),
            "a seen reader is trusted for a while"
        );
        assert_eq!(asked.get(), 3, "without asking discovery");
        assert!(
            !markers.any(t0 + READERS_TRUSTED_FOR, discover(vec![])),
            "then discovery is asked again"
        );
    }

    #[test]
    fn readers_of_other_topics_do_not_count() {
        let mut mix = ReaderMix::new(["/robot/grasp/markers"]);
        let readers = [
            reader("rt/grasp/markers", true),
            reader("rt/robot/grasp/markers", false),
            reader("rt/robot/grasp/hands", true),
        ];
        assert!(mix.newly_mixed(&readers).is_empty());
        assert_eq!(
            mix.newly_mixed(&[readers[1].clone(), reader("rt/robot/grasp/markers", true)]),
            vec!["/robot/grasp/markers".to_string()]
        );
    }
}
