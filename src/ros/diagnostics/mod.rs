//! What the node knows of its own health: why inputs go unanswered, the counters and timings of
//! the stats line, the report on /diagnostics, and the log (stderr, /rosout, rate-limited
//! warnings).

pub mod health;
pub mod logging;
pub mod reasons;
pub mod stats;
