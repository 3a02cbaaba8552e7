//! Why an input gets no answer, and where it came from: the keys of the node's counters, by the
//! names the stats line (and the log) use for them.

/// Where a rejected input came from: one topic, or the pair (frame and box-offset checks).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Source {
    Pose,
    Box,
    Pair,
    /// A detection array (one of its detections, or the whole message).
    Detections,
    /// A generate_grasps request.
    Service,
    /// `/tf` or `/tf_static`.
    Tf,
}

impl Source {
    pub fn name(self) -> &'static str {
        match self {
            Source::Pose => "pose",
            Source::Box => "box",
            Source::Pair => "pair",
            Source::Detections => "detections",
            Source::Service => "service",
            Source::Tf => "tf",
        }
    }
}

/// Why an input got no answer. The names are the stats counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Reason {
    /// The message could not be deserialised.
    Undecodable,
    NonFinite,
    BadStamp,
    ZeroQuaternion,
    DegenerateBox,
    BoxTooFar,
    FrameMismatch,
    /// A detection's box has a zero or negative extent.
    NonPositiveSize,
    /// A detection's box is larger than `max_object_size` along some axis.
    ObjectTooLarge,
    /// No transform from the input's frame to `target_frame` at the input's stamp.
    NoTransform,
}

impl Reason {
    pub const ALL: [Reason; 10] = [
        Reason::Undecodable,
        Reason::NonFinite,
        Reason::BadStamp,
        Reason::ZeroQuaternion,
        Reason::DegenerateBox,
        Reason::BoxTooFar,
        Reason::FrameMismatch,
        Reason::NonPositiveSize,
        Reason::ObjectTooLarge,
        Reason::NoTransform,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Reason::Undecodable => "undecodable",
            Reason::NonFinite => "non_finite",
            Reason::BadStamp => "bad_stamp",
            Reason::ZeroQuaternion => "zero_quaternion",
            Reason::DegenerateBox => "degenerate_box",
            Reason::BoxTooFar => "box_too_far",
            Reason::FrameMismatch => "frame_mismatch",
            Reason::NonPositiveSize => "non_positive_size",
            Reason::ObjectTooLarge => "object_too_large",
            Reason::NoTransform => "no_transform",
        }
    }
}

/// Why a message that was itself good was dropped unanswered. The names are the stats counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum DropReason {
    /// Its queue was full and it was the oldest.
    QueueFull,
    /// No partner came within `sync_timeout`.
    UnpairedTimeout,
    /// Paired, but the decoder was `queue_size` pairs behind.
    DecodeBacklog,
    /// It waited for a partner when time jumped back, and belonged to the old timeline.
    TimeJump,
}

impl DropReason {
    pub const ALL: [DropReason; 4] = [
        DropReason::QueueFull,
        DropReason::UnpairedTimeout,
        DropReason::DecodeBacklog,
        DropReason::TimeJump,
    ];

    pub fn name(self) -> &'static str {
        match self {
            DropReason::QueueFull => "queue_full",
            DropReason::UnpairedTimeout => "unpaired_timeout",
            DropReason::DecodeBacklog => "decode_backlog",
            DropReason::TimeJump => "time_jump",
        }
    }
}
