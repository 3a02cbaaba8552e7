//! Pairing `object/pose` with `object/box` by header stamp, in bounded queues, and the input
//! timeline that notices time going backwards.
//!
//! - Exact mode (`slop` 0): a message pairs with the waiting partner of the same stamp, as
//!   message_filters' ExactTime does; a pair sent again with a stamp already answered is paired
//!   (and answered) again.
//! - Approximate mode (`slop` > 0): a message pairs with the waiting partner whose stamp is nearest
//!   to its own, if within `slop`. Pairing happens on arrival, so a closer partner arriving later
//!   is not waited for; publish both topics at the same rate with near-equal stamps.
//! - Messages may arrive in any order (a box before its pose, two pairs swapped on the network):
//!   each queue is kept in stamp order.
//! - Each topic queues at most `capacity` unpaired messages; the oldest stamp is dropped to make room.
//! - A message unpaired for longer than `timeout` is dropped.
//! - [`Timeline`]: a stamp more than `time_jump_threshold` before the newest one seen is a jump back
//!   in time (a looped bag, a second replay, a restarted simulation); the node then drops the
//!   waiting messages of the old timeline (stamped more than the threshold after the new stamp)
//!   and keeps those of the new one, which may have arrived first.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use crate::ros::diagnostics::reasons::{DropReason, Source};
use crate::ros::msgs::Time;

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Topic {
    Pose,
    Box,
}

impl From<Topic> for Source {
    fn from(t: Topic) -> Self {
        match t {
            Topic::Pose => Source::Pose,
            Topic::Box => Source::Box,
        }
    }
}

/// A message the pairer dropped, for counters and the log.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Dropped {
    pub topic: Topic,
    pub stamp: Time,
    pub reason: DropReason,
}

/// A jump back in time: the newest stamp seen before it, and the stamp that jumped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimeJump {
    pub from: Time,
    pub to: Time,
}

/// The newest input stamp, on all input topics together and on each one.
///
/// A stamp is a jump back when it lies more than the threshold before both the newest stamp of its
/// own topic and the newest of all. Messages of different topics may overtake each other on the
/// way (a pose before the box sent ahead of it), so a stamp behind another topic's newest alone is
/// no jump; and once one topic has jumped, the others' first stamps of the new timeline are not a
/// second jump.
#[derive(Debug, Clone)]
pub struct Timeline<K> {
    newest: Option<Time>,
    per_topic: Vec<(K, Time)>,
    threshold_ns: i64,
}

impl<K: Copy + PartialEq> Timeline<K> {
    pub fn new(threshold: Duration) -> Timeline<K> {
        Timeline {
            newest: None,
            per_topic: Vec::new(),
            threshold_ns: threshold.as_nanos().min(i64::MAX as u128) as i64,
        }
    }

    /// Follows a changed `time_jump_threshold`.
    pub fn set_threshold(&mut self, threshold: Duration) {
        self.threshold_ns = Timeline::<K>::new(threshold).threshold_ns;
    }

    /// Notes an input stamp of `topic`. A jump back is returned, and the timeline then starts again
    /// from that stamp.
    pub fn observe(&mut self, topic: K, stamp: Time) -> Option<TimeJump> {
        let behind = |newest: Time| newest.as_nanos() - stamp.as_nanos() > self.threshold_ns;
        let own = self.per_topic.iter().position(|(k, _)| *k == topic);
        let jump = match (self.newest, own.map(|i| self.per_topic[i].1)) {
            (Some(all), Some(mine)) if behind(all) && behind(mine) => {
                Some(TimeJump { from: all, to: stamp })
            }
            _ => None,
        };
        match own {
            Some(i)
                if jump.is_some() || stamp > self.per_topic[i].1 || behind(self.per_topic[i].1) =>
            {
                self.per_topic[i].1 = stamp
            }
            Some(_) => {}
            None => self.per_topic.push((topic, stamp)),
        }
        if jump.is_some() || self.newest.is_none_or(|n| stamp > n) {
            self.newest = Some(stamp);
        }
        jump
    }

    /// The last stamp of the new timeline after `jump`: a later one lies more than the threshold
    /// after the stamp jumped to, so, seen from there, that stamp was a jump back from it (the
    /// jump's own criterion). Messages waiting with later stamps belong to the timeline left behind.
    pub fn new_timeline_ends(&self, jump: TimeJump) -> Time {
        Time::from_nanos(jump.to.as_nanos().saturating_add(self.threshold_ns))
    }
}

struct Waiting<T> {
    stamp: i64,
    arrived: Instant,
    msg: T,
}

/// One topic's queue of unpaired messages, in stamp order.
struct Side<T> {
    topic: Topic,
    queue: VecDeque<Waiting<T>>,
}

impl<T> Side<T> {
    fn new(topic: Topic) -> Self {
        Self { topic, queue: VecDeque::new() }
    }

    /// The waiting message nearest to `stamp` within `slop` ns, taken out of the queue.
    fn take_partner(&mut self, stamp: i64, slop: i64) -> Option<T> {
        let start = self.queue.partition_point(|w| w.stamp < stamp - slop);
        let best = (start..self.queue.len())
            .take_while(|&i| self.queue[i].stamp <= stamp + slop)
            .min_by_key(|&i| (self.queue[i].stamp - stamp).abs())?;
        self.queue.remove(best).map(|w| w.msg)
    }

    /// Queues a message in stamp order (after any of the same stamp), dropping the oldest stamp
    /// when full.
    fn enqueue(
        &mut self,
        stamp: i64,
        msg: T,
        now: Instant,
        capacity: usize,
        dropped: &mut Vec<Dropped>,
    ) {
        while self.queue.len() >= capacity {
            let old = self.queue.pop_front().expect("a full queue has a front");
            dropped.push(Dropped {
                topic: self.topic,
                stamp: Time::from_nanos(old.stamp),
                reason: DropReason::QueueFull,
            });
        }
        let at = self.queue.partition_point(|w| w.stamp <= stamp);
        self.queue.insert(at, Waiting { stamp, arrived: now, msg });
    }

    fn expire(&mut self, now: Instant, timeout: Duration, dropped: &mut Vec<Dropped>) {
        let topic = self.topic;
        self.queue.retain(|w| {
            let keep = now.duration_since(w.arrived) <= timeout;
            if !keep {
                dropped.push(Dropped {
                    topic,
                    stamp: Time::from_nanos(w.stamp),
                    reason: DropReason::UnpairedTimeout,
                });
            }
            keep
        });
    }

    /// Drops the waiting messages stamped after `last` (the queue is in stamp order).
    fn drop_after(&mut self, last: i64, reason: DropReason, dropped: &mut Vec<Dropped>) {
        let topic = self.topic;
        let keep = self.queue.partition_point(|w| w.stamp <= last);
        dropped.extend(self.queue.drain(keep..).map(|w| Dropped {
            topic,
            stamp: Time::from_nanos(w.stamp),
            reason,
        }));
    }
}

/// The pose/box pairer. `P` and `B` are the message types (or anything carried with them).
pub struct Pairer<P, B> {
    poses: Side<P>,
    boxes: Side<B>,
    slop_ns: i64,
    timeout: Duration,
    capacity: usize,
}

impl<P, B> Pairer<P, B> {
    pub fn new(slop_seconds: f64, timeout: Duration, capacity: usize) -> Self {
        assert!(capacity > 0, "a pairing queue holds at least one message");
        Self {
            poses: Side::new(Topic::Pose),
            boxes: Side::new(Topic::Box),
            slop_ns: (slop_seconds * 1e9).round() as i64,
            timeout,
            capacity,
        }
    }

    /// Follows a changed `sync_slop` and `sync_timeout`; waiting messages stay.
    pub fn set_window(&mut self, slop_seconds: f64, timeout: Duration) {
        self.slop_ns = (slop_seconds * 1e9).round() as i64;
        self.timeout = timeout;
    }

    /// A pose arrived; returns the pair it completes, if any.
    pub fn push_pose(
        &mut self,
        stamp: Time,
        msg: P,
        now: Instant,
        dropped: &mut Vec<Dropped>,
    ) -> Option<(P, B)> {
        self.expire(now, dropped);
        match self.boxes.take_partner(stamp.as_nanos(), self.slop_ns) {
            Some(b) => Some((msg, b)),
            None => {
                self.poses.enqueue(stamp.as_nanos(), msg, now, self.capacity, dropped);
                None
            }
        }
    }

    /// A box arrived; returns the pair it completes, if any.
    pub fn push_box(
        &mut self,
        stamp: Time,
        msg: B,
        now: Instant,
        dropped: &mut Vec<Dropped>,
    ) -> Option<(P, B)> {
        self.expire(now, dropped);
        match self.poses.take_partner(stamp.as_nanos(), self.slop_ns) {
            Some(p) => Some((p, msg)),
            None => {
                self.boxes.enqueue(stamp.as_nanos(), msg, now, self.capacity, dropped);
                None
            }
        }
    }

    /// Drops every message that has waited longer than the timeout.
    pub fn expire(&mut self, now: Instant, dropped: &mut Vec<Dropped>) {
        self.poses.expire(now, self.timeout, dropped);
        self.boxes.expire(now, self.timeout, dropped);
    }

    /// Drops the waiting messages of the timeline a jump back left (stamped after `last`, see
    /// [`Timeline::new_timeline_ends`]). Those of the new timeline stay: a box can overtake its pose
    /// on the way, and the pose is then the message that shows the jump.
    pub fn drop_old_timeline(&mut self, last: Time, dropped: &mut Vec<Dropped>) {
        self.poses.drop_after(last.as_nanos(), DropReason::TimeJump, dropped);
        self.boxes.drop_after(last.as_nanos(), DropReason::TimeJump, dropped);
    }

    /// Messages waiting for a partner, (poses, boxes).
    pub fn waiting(&self) -> (usize, usize) {
        (self.poses.queue.len(), self.boxes.queue.len())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(ms: i64) -> Time {
        Time::from_nanos(ms * 1_000_000)
    }

    fn exact() -> Pairer<i64, i64> {
        Pairer::new(0.0, Duration::from_secs(1), 4)
    }

    #[test]
    fn exact_stamps_pair_in_any_arrival_order() {
        let (mut s, now, mut ev) = (exact(), Instant::now(), Vec::new());
        assert_eq!(s.push_pose(t(10), 10, now, &mut ev), None);
        assert_eq!(s.push_pose(t(20), 20, now, &mut ev), None);
        assert_eq!(s.push_box(t(10), 10, now, &mut ev), Some((10, 10)));
        assert_eq!(s.push_box(t(30), 30, now, &mut ev), None);
        assert_eq!(s.push_pose(t(30), 30, now, &mut ev), Some((30, 30)));
        assert_eq!(s.waiting(), (1, 0));
        // a box older than the newest stamp still pairs with its pose: small reordering
        assert_eq!(s.push_box(t(20), 20, now, &mut ev), Some((20, 20)));
        assert!(ev.is_empty());
        assert_eq!(s.waiting(), (0, 0));
    }

    #[test]
    fn two_pairs_swapped_on_the_network_still_pair() {
        let (mut s, now, mut ev) = (exact(), Instant::now(), Vec::new());
        assert_eq!(s.push_pose(t(20), 20, now, &mut ev), None);
        assert_eq!(s.push_pose(t(10), 10, now, &mut ev), None);
        assert_eq!(s.push_box(t(20), 20, now, &mut ev), Some((20, 20)));
        assert_eq!(s.push_box(t(10), 10, now, &mut ev), Some((10, 10)));
        assert!(ev.is_empty());
    }

    #[test]
    fn a_stamp_sent_again_is_paired_again() {
        let (mut s, now, mut ev) = (exact(), Instant::now(), Vec::new());
        s.push_pose(t(10), 1, now, &mut ev);
        assert_eq!(s.push_box(t(10), 1, now, &mut ev), Some((1, 1)));
        s.push_box(t(10), 2, now, &mut ev);
        assert_eq!(s.push_pose(t(10), 2, now, &mut ev), Some((2, 2)));
        assert!(ev.is_empty());
    }

    #[test]
    fn exact_mode_does_not_pair_near_stamps() {
        let (mut s, now, mut ev) = (exact(), Instant::now(), Vec::new());
        s.push_pose(t(10), 1, now, &mut ev);
        assert_eq!(s.push_box(t(11), 2, now, &mut ev), None);
    }

    #[test]
    fn approximate_mode_takes_the_nearest_within_slop() {
        let (mut s, now, mut ev) =
            (Pairer::<i64, i64>::new(0.005, Duration::from_secs(1), 8), Instant::now(), Vec::new());
        s.push_box(t(100), 100, now, &mut ev);
        s.push_box(t(120), 120, now, &mut ev);
        s.push_box(t(104), 104, now, &mut ev); // out of order: queued in stamp order
        assert_eq!(s.push_pose(t(103), 103, now, &mut ev), Some((103, 104)));
        assert_eq!(s.push_pose(t(110), 110, now, &mut ev), None); // 10 ms from both neighbours
        assert_eq!(s.waiting(), (1, 2));
    }

    #[test]
    fn time_jumps_back_beyond_the_threshold_only() {
        let mut line = Timeline::new(Duration::from_secs(1));
        assert_eq!(line.observe(Topic::Pose, t(60_000)), None);
        assert_eq!(line.observe(Topic::Pose, t(59_500)), None, "half a second back is reordering");
        assert_eq!(line.observe(Topic::Pose, t(60_000)), None, "the same stamp again is no jump");
        assert_eq!(
            line.observe(Topic::Pose, t(1_000)),
            Some(TimeJump { from: t(60_000), to: t(1_000) })
        );
        // the new timeline goes on from the stamp that jumped
        assert_eq!(line.observe(Topic::Pose, t(1_033)), None);
        assert_eq!(
            line.observe(Topic::Pose, t(500)),
            None,
            "0.53 s before the newest of the new timeline"
        );
        assert_eq!(line.observe(Topic::Pose, t(60_000)), None, "forward is never a jump");
    }

    #[test]
    fn topics_overtaking_each_other_are_no_jump() {
        let mut line = Timeline::new(Duration::from_secs(1));
        line.observe(Topic::Pose, t(2_000));
        line.observe(Topic::Box, t(2_000));
        // the pose sent 10 s after a box overtakes it: the box is behind the newest pose, not its own
        assert_eq!(line.observe(Topic::Pose, t(12_000)), None);
        assert_eq!(line.observe(Topic::Box, t(2_033)), None);
        assert_eq!(line.observe(Topic::Box, t(12_000)), None);
    }

    #[test]
    fn a_replay_restarting_is_one_jump_whichever_topic_comes_first() {
        let mut line = Timeline::new(Duration::from_secs(1));
        for ms in [1_000, 5_000, 9_000] {
            line.observe(Topic::Pose, t(ms));
            line.observe(Topic::Box, t(ms));
        }
        assert_eq!(
            line.observe(Topic::Box, t(1_000)),
            Some(TimeJump { from: t(9_000), to: t(1_000) })
        );
        assert_eq!(
            line.observe(Topic::Pose, t(1_000)),
            None,
            "the pose of the new pass follows the box's jump"
        );
        assert_eq!(line.observe(Topic::Pose, t(5_000)), None);
        assert_eq!(line.observe(Topic::Box, t(5_000)), None);
    }

    #[test]
    fn a_jump_drops_the_old_timelines_messages_as_time_jumps() {
        let (mut s, now, mut ev) = (exact(), Instant::now(), Vec::new());
        s.push_pose(t(60_000), 1, now, &mut ev);
        s.push_box(t(60_033), 2, now, &mut ev);
        s.drop_old_timeline(t(2_000), &mut ev);
        assert_eq!(
            ev,
            vec![
                Dropped { topic: Topic::Pose, stamp: t(60_000), reason: DropReason::TimeJump },
                Dropped { topic: Topic::Box, stamp: t(60_033), reason: DropReason::TimeJump },
            ]
        );
        assert_eq!(s.waiting(), (0, 0));
        s.push_pose(t(1_000), 3, now, &mut ev);
        assert_eq!(s.push_box(t(1_000), 3, now, &mut ev), Some((3, 3)));
    }

    #[test]
    fn a_box_of_the_new_timeline_that_overtook_its_pose_survives_the_jump() {
        let (mut s, now, mut ev) = (exact(), Instant::now(), Vec::new());
        let mut line = Timeline::new(Duration::from_secs(1));
        for (topic, stamp) in
            [(Topic::Pose, t(1_000)), (Topic::Box, t(1_000)), (Topic::Pose, t(101_000))]
        {
            assert_eq!(line.observe(topic, stamp), None);
        }
        s.push_pose(t(1_000), 1, now, &mut ev);
        s.push_box(t(1_000), 1, now, &mut ev);
        s.push_pose(t(101_000), 2, now, &mut ev); // waits for a box that never comes
                                                  // the replay restarts at 1 s: its box arrives first, behind only the pose topic's newest
        assert_eq!(line.observe(Topic::Box, t(1_000)), None);
        assert_eq!(s.push_box(t(1_000), 3, now, &mut ev), None);
        let jump = line.observe(Topic::Pose, t(1_000)).expect("the pose shows the jump");
        assert_eq!(line.new_timeline_ends(jump), t(2_000));
        s.drop_old_timeline(line.new_timeline_ends(jump), &mut ev);
        assert_eq!(
            ev,
            vec![Dropped { topic: Topic::Pose, stamp: t(101_000), reason: DropReason::TimeJump }]
        );
        assert_eq!(s.push_pose(t(1_000), 3, now, &mut ev), Some((3, 3)));
    }

    #[test]
    fn full_queues_drop_their_oldest_stamp() {
        let (mut s, now, mut ev) = (exact(), Instant::now(), Vec::new());
        for k in [3, 0, 5, 1, 4, 2] {
            s.push_pose(t(k), k, now, &mut ev);
        }
        assert_eq!(s.waiting(), (4, 0));
        let dropped: Vec<Time> = ev.iter().map(|d| d.stamp).collect();
        assert_eq!(dropped, vec![t(0), t(1)]);
        assert!(ev.iter().all(|d| d.reason == DropReason::QueueFull && d.topic == Topic::Pose));
        assert_eq!(s.push_box(t(1), 1, now, &mut ev), None);
        assert_eq!(s.push_box(t(2), 2, now, &mut ev), Some((2, 2)));
    }

    #[test]
    fn unpaired_messages_time_out() {
        let (mut s, now, mut ev) = (exact(), Instant::now(), Vec::new());
        s.push_pose(t(1), 1, now, &mut ev);
        s.push_box(t(2), 2, now + Duration::from_millis(600), &mut ev);
        s.expire(now + Duration::from_millis(1100), &mut ev);
        assert_eq!(
            ev,
            vec![Dropped { topic: Topic::Pose, stamp: t(1), reason: DropReason::UnpairedTimeout }]
        );
        assert_eq!(s.waiting(), (0, 1));
        // a late partner finds nothing to pair with and waits in its turn
        assert_eq!(s.push_box(t(3), 3, now + Duration::from_millis(1200), &mut ev), None);
        assert_eq!(s.push_pose(t(3), 3, now + Duration::from_millis(1200), &mut ev), Some((3, 3)));
    }
}
