//! Output topics read by reliable and best-effort subscribers at once (a planner beside a
//! monitoring tool). A reliable RustDDS writer frees a sample at its clean-up only once every
//! matched reader acknowledged it, and a best-effort reader never does, so such a writer keeps
//! `output_max_samples` samples more than it would otherwise: the node says so once per topic.

use std::collections::BTreeSet;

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
        ReaderMix { outputs: output_topics.into_iter().map(dds_topic_name).collect(), mixed: BTreeSet::new() }
    }

    /// The outputs (ROS names) that have just come to have reliable and best-effort readers at once;
    /// a topic that stops being mixed is reported again if it becomes mixed later.
    pub fn newly_mixed(&mut self, readers: &[DiscoveredReader]) -> Vec<String> {
        let mut now_mixed = BTreeSet::new();
        for topic in &self.outputs {
            let kinds = readers.iter().filter(|r| &r.dds_topic == topic);
            let (reliable, best_effort) = kinds.fold((false, false), |(r, b), reader| (r || reader.reliable, b || !reader.reliable));
            if reliable && best_effort {
                now_mixed.insert(topic.clone());
            }
        }
        let fresh = now_mixed.difference(&self.mixed).map(|t| format!("/{}", t.trim_start_matches("rt/"))).collect();
        self.mixed = now_mixed;
        fresh
    }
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
        let both = [reader("rt/grasp/hands", true), reader("rt/grasp/hands", false), reader("rt/other", false)];
        assert_eq!(mix.newly_mixed(&both), vec!["/grasp/hands".to_string()]);
        assert_eq!(mix.newly_mixed(&both), Vec::<String>::new(), "once while it lasts");
        assert_eq!(mix.newly_mixed(&[reader("rt/grasp/hands", false)]), Vec::<String>::new());
        assert_eq!(mix.newly_mixed(&both), vec!["/grasp/hands".to_string()], "again after it stopped");
    }

    #[test]
    fn readers_of_other_topics_do_not_count() {
        let mut mix = ReaderMix::new(["/robot/grasp/markers"]);
        let readers = [reader("rt/grasp/markers", true), reader("rt/robot/grasp/markers", false), reader("rt/robot/grasp/hands", true)];
        assert!(mix.newly_mixed(&readers).is_empty());
        assert_eq!(mix.newly_mixed(&[readers[1].clone(), reader("rt/robot/grasp/markers", true)]), vec!["/robot/grasp/markers".to_string()]);
    }
}
